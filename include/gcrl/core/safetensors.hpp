// Reading and writing the safetensors format (huggingface/safetensors), so weights move
// between gcrl and PyTorch in both directions. Layout: an 8-byte little-endian header
// length N, N bytes of JSON {"name": {"dtype", "shape", "data_offsets": [begin, end]},
// "__metadata__": {string: string}}, then the tensor bytes, packed without gaps.
//
// The reader checks everything a malformed or truncated file can get wrong and names the
// file and the tensor in its errors; it tracks which tensors were read, so a caller can
// insist that every tensor in a file was consumed.
#pragma once

#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <ranges>
#include <set>
#include <span>
#include <string>
#include <type_traits>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/whole_file.hpp"

namespace gcrl {

enum class DType { F64, F32, I64, I32, U64, U8 };

inline const char* dtype_name(DType dtype) {
  switch (dtype) {
    case DType::F64: return "F64";
    case DType::F32: return "F32";
    case DType::I64: return "I64";
    case DType::I32: return "I32";
    case DType::U64: return "U64";
    case DType::U8: return "U8";
  }
  return "?";
}

inline std::size_t dtype_size(DType dtype) {
  switch (dtype) {
    case DType::F64: case DType::I64: case DType::U64: return 8;
    case DType::F32: case DType::I32: return 4;
    case DType::U8: return 1;
  }
  return 0;
}

template <class T>
constexpr DType dtype_of() {
  if constexpr (std::is_same_v<T, double>) return DType::F64;
  else if constexpr (std::is_same_v<T, float>) return DType::F32;
  else if constexpr (std::is_same_v<T, std::int64_t>) return DType::I64;
  else if constexpr (std::is_same_v<T, std::int32_t>) return DType::I32;
  else if constexpr (std::is_same_v<T, std::uint64_t>) return DType::U64;
  else if constexpr (std::is_same_v<T, std::uint8_t>) return DType::U8;
  else static_assert(sizeof(T) == 0, "no safetensors dtype for this type");
}

using Shape = std::vector<std::int64_t>;

inline std::string shape_string(const Shape& shape) {
  std::string text = "[";
  for (std::size_t i = 0; i < shape.size(); ++i) text += (i ? ", " : "") + std::to_string(shape[i]);
  return text + "]";
}

namespace detail {

static_assert(std::endian::native == std::endian::little, "safetensors I/O assumes a little-endian host");

inline void append_json_string(std::string& out, const std::string& text) {
  out += '"';
  for (unsigned char c : text) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += char(c);
    } else if (c < 0x20) {
      char buffer[8];
      std::snprintf(buffer, sizeof buffer, "\\u%04x", c);
      out += buffer;
    } else {
      out += char(c);
    }
  }
  out += '"';
}

// A parser for exactly the JSON a safetensors header holds.
class HeaderParser {
 public:
  HeaderParser(std::string_view text, const std::string& file) : text_(text), file_(file) {}

  void expect(char c) {
    skip_space();
    if (position_ >= text_.size() || text_[position_] != c) fail(std::string("expected '") + c + "'");
    ++position_;
  }
  bool consume(char c) {
    skip_space();
    if (position_ < text_.size() && text_[position_] == c) {
      ++position_;
      return true;
    }
    return false;
  }
  std::string string() {
    expect('"');
    std::string out;
    while (true) {
      if (position_ >= text_.size()) fail("unterminated string");
      char c = text_[position_++];
      if (c == '"') return out;
      if (c != '\\') {
        out += c;
        continue;
      }
      if (position_ >= text_.size()) fail("unterminated escape");
      char e = text_[position_++];
      switch (e) {
        case '"': case '\\': case '/': out += e; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'n': out += '\n'; break;
        case 'r': out += '\r'; break;
        case 't': out += '\t'; break;
        case 'u': append_utf8(out, hex4()); break;
        default: fail("bad escape");
      }
    }
  }
  std::int64_t integer() {
    skip_space();
    std::size_t begin = position_;
    if (position_ < text_.size() && text_[position_] == '-') ++position_;
    while (position_ < text_.size() && text_[position_] >= '0' && text_[position_] <= '9') ++position_;
    if (position_ == begin || (position_ == begin + 1 && text_[begin] == '-')) fail("expected an integer");
    if (position_ - begin > 18) fail("integer out of range");
    return std::stoll(std::string(text_.substr(begin, position_ - begin)));
  }
  std::vector<std::int64_t> integer_array() {
    std::vector<std::int64_t> values;
    expect('[');
    if (consume(']')) return values;
    do values.push_back(integer());
    while (consume(','));
    expect(']');
    return values;
  }
  bool at_end() {
    skip_space();
    return position_ == text_.size();
  }
  [[noreturn]] void fail(const std::string& what) const {
    throw Error(file_ + ": malformed safetensors header at byte " + std::to_string(position_) + ": " + what);
  }

 private:
  void skip_space() {
    while (position_ < text_.size() &&
           (text_[position_] == ' ' || text_[position_] == '\n' || text_[position_] == '\r' || text_[position_] == '\t'))
      ++position_;
  }
  unsigned hex4() {
    if (position_ + 4 > text_.size()) fail("short \\u escape");
    unsigned value = 0;
    for (int i = 0; i < 4; ++i) {
      char c = text_[position_++];
      value <<= 4;
      if (c >= '0' && c <= '9') value |= unsigned(c - '0');
      else if (c >= 'a' && c <= 'f') value |= unsigned(c - 'a' + 10);
      else if (c >= 'A' && c <= 'F') value |= unsigned(c - 'A' + 10);
      else fail("bad \\u escape");
    }
    return value;
  }
  static void append_utf8(std::string& out, unsigned cp) {
    if (cp < 0x80) {
      out += char(cp);
    } else if (cp < 0x800) {
      out += char(0xC0 | (cp >> 6));
      out += char(0x80 | (cp & 0x3F));
    } else {
      out += char(0xE0 | (cp >> 12));
      out += char(0x80 | ((cp >> 6) & 0x3F));
      out += char(0x80 | (cp & 0x3F));
    }
  }

  std::string_view text_;
  const std::string& file_;
  std::size_t position_ = 0;
};

inline DType parse_dtype(const std::string& name, HeaderParser& parser) {
  for (DType d : {DType::F64, DType::F32, DType::I64, DType::I32, DType::U64, DType::U8})
    if (name == dtype_name(d)) return d;
  parser.fail("unsupported dtype '" + name + "'");
}

}  // namespace detail

// Collects tensors and metadata, then writes them in one go. save() writes the file whole or
// not at all (core/whole_file.hpp).
class SafetensorsWriter {
 public:
  // Any contiguous range of a supported scalar type (a vector, a span, an Eigen map's span).
  template <std::ranges::contiguous_range Range>
  void add(const std::string& name, const Shape& shape, const Range& range) {
    using T = std::remove_cv_t<std::ranges::range_value_t<Range>>;
    const std::span<const T> data(std::ranges::data(range), std::ranges::size(range));
    std::size_t count = 1;
    for (auto extent : shape) count *= static_cast<std::size_t>(extent);
    if (count != data.size())
      throw Error("safetensors: tensor '" + name + "' has " + std::to_string(data.size()) +
                  " values but shape " + shape_string(shape));
    if (!names_.insert(name).second) throw Error("safetensors: tensor '" + name + "' added twice");
    Entry entry{name, dtype_of<T>(), shape, std::vector<char>(data.size() * sizeof(T))};
    if (!data.empty()) std::memcpy(entry.bytes.data(), data.data(), entry.bytes.size());
    entries_.push_back(std::move(entry));
  }

  void add_metadata(const std::string& key, const std::string& value) { metadata_[key] = value; }

  void save(const std::filesystem::path& path) const {
    std::string header = "{";
    bool first = true;
    if (!metadata_.empty()) {
      header += "\"__metadata__\":{";
      for (auto it = metadata_.begin(); it != metadata_.end(); ++it) {
        if (it != metadata_.begin()) header += ',';
        detail::append_json_string(header, it->first);
        header += ':';
        detail::append_json_string(header, it->second);
      }
      header += '}';
      first = false;
    }
    std::size_t offset = 0;
    for (const auto& entry : entries_) {
      if (!first) header += ',';
      first = false;
      detail::append_json_string(header, entry.name);
      header += ":{\"dtype\":\"";
      header += dtype_name(entry.dtype);
      header += "\",\"shape\":[";
      for (std::size_t i = 0; i < entry.shape.size(); ++i) header += (i ? "," : "") + std::to_string(entry.shape[i]);
      header += "],\"data_offsets\":[" + std::to_string(offset) + "," + std::to_string(offset + entry.bytes.size()) +
                "]}";
      offset += entry.bytes.size();
    }
    header += '}';
    while (header.size() % 8 != 0) header += ' ';  // keeps the tensor data 8-byte aligned

    replace_file_by_stream(path, [&](std::ostream& out) {
      const std::uint64_t header_size = header.size();
      out.write(reinterpret_cast<const char*>(&header_size), sizeof header_size);
      out.write(header.data(), std::streamsize(header.size()));
      for (const auto& entry : entries_) out.write(entry.bytes.data(), std::streamsize(entry.bytes.size()));
    });
  }

 private:
  struct Entry {
    std::string name;
    DType dtype;
    Shape shape;
    std::vector<char> bytes;
  };
  std::vector<Entry> entries_;
  std::set<std::string> names_;
  std::map<std::string, std::string> metadata_;
};

// A whole safetensors file in memory, validated on load.
class SafetensorsFile {
 public:
  struct TensorEntry {
    DType dtype;
    Shape shape;
    std::size_t begin, end;  // byte offsets into the data section
  };

  static SafetensorsFile load(const std::filesystem::path& path) {
    SafetensorsFile file;
    file.path_ = path.string();
    std::ifstream in(path, std::ios::binary);
    if (!in) throw Error("cannot open '" + file.path_ + "'");
    in.seekg(0, std::ios::end);
    const auto file_size = static_cast<std::uint64_t>(in.tellg());
    in.seekg(0);
    if (file_size < 8) throw Error(file.path_ + ": truncated safetensors file (" + std::to_string(file_size) + " bytes)");
    std::uint64_t header_size = 0;
    in.read(reinterpret_cast<char*>(&header_size), 8);
    if (header_size > file_size - 8 || header_size > (std::uint64_t(100) << 20))
      throw Error(file.path_ + ": truncated or corrupt safetensors file: header of " + std::to_string(header_size) +
                  " bytes, file of " + std::to_string(file_size));
    std::string header(header_size, '\0');
    in.read(header.data(), std::streamsize(header_size));
    file.data_.resize(file_size - 8 - header_size);
    in.read(file.data_.data(), std::streamsize(file.data_.size()));
    if (!in) throw Error(file.path_ + ": read error");
    file.parse_header(header);
    return file;
  }

  const std::string& path() const { return path_; }
  bool contains(const std::string& name) const { return tensors_.count(name) != 0; }
  const std::map<std::string, TensorEntry>& tensors() const { return tensors_; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

  std::string metadata(const std::string& key) const {
    auto it = metadata_.find(key);
    if (it == metadata_.end()) throw Error(path_ + ": metadata key '" + key + "' missing");
    return it->second;
  }

  const TensorEntry& entry(const std::string& name) const {
    auto it = tensors_.find(name);
    if (it == tensors_.end()) throw Error(path_ + ": tensor '" + name + "' missing from the file");
    return it->second;
  }

  // Copies tensor `name` into `out`, checking dtype and shape; marks it consumed.
  template <class T>
  void read(const std::string& name, const Shape& expected_shape, std::span<T> out) {
    const auto& tensor = entry(name);
    if (tensor.dtype != dtype_of<T>())
      throw Error(path_ + ": tensor '" + name + "' is stored as " + dtype_name(tensor.dtype) + ", expected " +
                  dtype_name(dtype_of<T>()));
    if (tensor.shape != expected_shape)
      throw Error(path_ + ": tensor '" + name + "' has shape " + shape_string(tensor.shape) + " in the file, expected " +
                  shape_string(expected_shape));
    if (out.size() * sizeof(T) != tensor.end - tensor.begin)
      throw Error(path_ + ": tensor '" + name + "' does not fit its destination");
    if (!out.empty()) std::memcpy(out.data(), data_.data() + tensor.begin, tensor.end - tensor.begin);
    consumed_.insert(name);
  }
  template <class T>
  std::vector<T> read_vector(const std::string& name) {
    const auto& tensor = entry(name);
    std::vector<T> out((tensor.end - tensor.begin) / dtype_size(tensor.dtype));
    read(name, tensor.shape, std::span<T>(out));
    return out;
  }

  // Throws, naming them, if some tensors were never read.
  void require_all_consumed() const {
    std::string unused;
    for (const auto& [name, tensor] : tensors_)
      if (!consumed_.count(name)) unused += (unused.empty() ? "'" : ", '") + name + "'";
    if (!unused.empty()) throw Error(path_ + ": the file holds tensors the model does not have: " + unused);
  }

 private:
  void parse_header(const std::string& header) {
    detail::HeaderParser parser(header, path_);
    parser.expect('{');
    if (!parser.consume('}')) {
      do {
        std::string name = parser.string();
        parser.expect(':');
        if (name == "__metadata__") {
          parser.expect('{');
          if (!parser.consume('}')) {
            do {
              std::string key = parser.string();
              parser.expect(':');
              metadata_[key] = parser.string();
            } while (parser.consume(','));
            parser.expect('}');
          }
          continue;
        }
        TensorEntry tensor{DType::U8, {}, 0, 0};
        bool has_dtype = false, has_shape = false, has_offsets = false;
        parser.expect('{');
        do {
          std::string field = parser.string();
          parser.expect(':');
          if (field == "dtype") {
            tensor.dtype = detail::parse_dtype(parser.string(), parser);
            has_dtype = true;
          } else if (field == "shape") {
            tensor.shape = parser.integer_array();
            has_shape = true;
          } else if (field == "data_offsets") {
            auto offsets = parser.integer_array();
            if (offsets.size() != 2 || offsets[0] < 0 || offsets[1] < offsets[0])
              throw Error(path_ + ": tensor '" + name + "' has invalid data_offsets");
            tensor.begin = std::size_t(offsets[0]);
            tensor.end = std::size_t(offsets[1]);
            has_offsets = true;
          } else {
            parser.fail("unknown field '" + field + "' in tensor '" + name + "'");
          }
        } while (parser.consume(','));
        parser.expect('}');
        if (!has_dtype || !has_shape || !has_offsets)
          throw Error(path_ + ": tensor '" + name + "' lacks dtype, shape or data_offsets");
        std::size_t count = 1;
        for (auto extent : tensor.shape) {
          if (extent < 0) throw Error(path_ + ": tensor '" + name + "' has a negative extent");
          count *= std::size_t(extent);
        }
        if (count * dtype_size(tensor.dtype) != tensor.end - tensor.begin)
          throw Error(path_ + ": tensor '" + name + "' spans " + std::to_string(tensor.end - tensor.begin) +
                      " bytes, but " + dtype_name(tensor.dtype) + " " + shape_string(tensor.shape) + " needs " +
                      std::to_string(count * dtype_size(tensor.dtype)));
        if (tensor.end > data_.size())
          throw Error(path_ + ": truncated file: tensor '" + name + "' ends at byte " + std::to_string(tensor.end) +
                      " of a data section of " + std::to_string(data_.size()));
        if (!tensors_.emplace(name, tensor).second) throw Error(path_ + ": tensor '" + name + "' appears twice");
      } while (parser.consume(','));
      parser.expect('}');
    }
    if (!parser.at_end()) parser.fail("trailing characters after the header");
    // The tensors must tile the data section exactly: no overlaps, no gaps, nothing after.
    std::vector<std::pair<std::size_t, std::size_t>> spans;
    for (const auto& [name, tensor] : tensors_) spans.emplace_back(tensor.begin, tensor.end);
    std::sort(spans.begin(), spans.end());
    std::size_t expected = 0;
    for (auto [begin, end] : spans) {
      if (begin != expected) throw Error(path_ + ": tensor data overlaps or leaves gaps at byte " + std::to_string(begin));
      expected = end;
    }
    if (expected != data_.size())
      throw Error(path_ + ": " + std::to_string(data_.size() - expected) + " bytes after the last tensor");
  }

  std::string path_;
  std::vector<char> data_;
  std::map<std::string, TensorEntry> tensors_;
  std::map<std::string, std::string> metadata_;
  std::set<std::string> consumed_;
};

}  // namespace gcrl
