// Offline datasets in D4RL's HDF5 layout (v2 gym-mujoco files; the key table is in
// decision_transformer_d4rl_mujoco.md §2.3), through HDF5's C API. Needs the gcrl::hdf5
// CMake component (GCRL_WITH_HDF5, Debian's libhdf5-dev).
//
//   write_d4rl_hdf5(path, dataset, metadata)   writes what D4RL's generation scripts write:
//     observations, actions, next_observations, rewards (N,) as float32 (float64 on request),
//     terminals and timeouts as h5py stores numpy bool (an enum over int8, FALSE=0, TRUE=1),
//     infos/qpos, infos/qvel, metadata/<key> scalars; every array chunked and gzip-compressed.
//     The file appears complete or not at all (core/whole_file.hpp).
//   read_d4rl_hdf5<S>(path)                     accepts what D4RL files contain: float32 or
//     float64 arrays (medium-replay is float64), rewards (N,) or (N, 1), flags as h5py bool
//     or any integer type holding 0/1, next_observations and infos/ optional; other keys
//     (infos/action_log_probs, metadata/policy/...) are ignored.
//   read_d4rl_metadata(path)                    the scalar strings and numbers under metadata/.
//
// Malformed input throws gcrl::Error naming the file and the key (missing key, rank or
// shape, dtype, row counts, non-finite values). A truncated file, a file that is not HDF5,
// or damaged compressed data is refused with HDF5's own innermost message ("truncated file:
// eof = ..."). One limit is HDF5's: before 2.0 the library does not check every field of an
// object header it decodes (a chunk layout's element size, an enum's members), so a file
// damaged there can crash inside HDF5 itself; nothing above its API can prevent that.
// HDF5's automatic error printing is silenced while these functions run and restored after.
// Debian's serial HDF5 is not thread-safe: do not call these from several threads at once.
#pragma once

#include <hdf5.h>

#include <algorithm>
#include <bit>
#include <cfloat>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <new>
#include <string>
#include <system_error>
#include <tuple>
#include <type_traits>
#include <utility>
#include <variant>
#include <vector>

#include "gcrl/core/error.hpp"
#include "gcrl/core/whole_file.hpp"
#include "gcrl/data/offline_dataset.hpp"

namespace gcrl::data {

using MetadataValue = std::variant<std::string, std::int64_t, double>;
// Keys are paths below metadata/: "algorithm", "iteration", "policy/nonlinearity".
using D4rlMetadata = std::map<std::string, MetadataValue>;

enum class FloatPrecision { Float32, Float64 };

struct D4rlWriteOptions {
  FloatPrecision precision = FloatPrecision::Float32;  // D4RL's medium/expert files: float32
  int gzip_level = 4;                                   // h5py's compression="gzip" default
};

namespace hdf5 {

// Silences HDF5's automatic error-stack printing for its lifetime, restoring what was set.
class ErrorPrintingOff {
 public:
  ErrorPrintingOff() {
    saved_ok_ = H5Eget_auto2(H5E_DEFAULT, &saved_function_, &saved_data_) >= 0;
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
  }
  ~ErrorPrintingOff() {
    if (saved_ok_) H5Eset_auto2(H5E_DEFAULT, saved_function_, saved_data_);
  }
  ErrorPrintingOff(const ErrorPrintingOff&) = delete;
  ErrorPrintingOff& operator=(const ErrorPrintingOff&) = delete;

 private:
  H5E_auto2_t saved_function_ = nullptr;
  void* saved_data_ = nullptr;
  bool saved_ok_ = false;
};

// The innermost message on HDF5's error stack (the cause: "truncated file: eof = ...").
inline std::string last_error() {
  std::string message;
  const auto collect = [](unsigned, const H5E_error2_t* error, void* data) -> herr_t {
    try {  // nothing may unwind through HDF5's C frames
      if (error != nullptr && error->desc != nullptr) *static_cast<std::string*>(data) = error->desc;
    } catch (...) {
    }
    return 0;
  };
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_DOWNWARD, collect, &message);
  H5Eclear2(H5E_DEFAULT);
  return message.empty() ? std::string("HDF5 error") : message;
}

[[noreturn]] inline void fail(const std::string& what) { throw Error(what + " (" + last_error() + ")"); }

inline void check(herr_t status, const std::string& what) {
  if (status < 0) fail(what);
}

// An owned hid_t: a file, group, dataset, dataspace, datatype or property list.
class Handle {
 public:
  using Closer = herr_t (*)(hid_t);
  Handle() = default;
  Handle(hid_t id, Closer closer, const std::string& what) : id_(id), closer_(closer) {
    if (id < 0) fail(what);
  }
  Handle(Handle&& other) noexcept : id_(std::exchange(other.id_, H5I_INVALID_HID)), closer_(other.closer_) {}
  Handle& operator=(Handle&& other) noexcept {
    if (this != &other) {
      reset();
      id_ = std::exchange(other.id_, H5I_INVALID_HID);
      closer_ = other.closer_;
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  ~Handle() { reset(); }

  hid_t get() const { return id_; }
  // Closes now and reports failure (a file's close flushes it: the writer must know).
  void close(const std::string& what) {
    const hid_t id = std::exchange(id_, H5I_INVALID_HID);
    if (id >= 0) check(closer_(id), what);
  }

 private:
  void reset() noexcept {
    if (id_ >= 0) closer_(id_);
    id_ = H5I_INVALID_HID;
  }
  hid_t id_ = H5I_INVALID_HID;
  Closer closer_ = nullptr;
};

inline std::string dtype_name(hid_t type) {
  const std::size_t bits = 8 * H5Tget_size(type);
  switch (H5Tget_class(type)) {
    case H5T_FLOAT: return "float" + std::to_string(bits);
    case H5T_INTEGER: return (H5Tget_sign(type) == H5T_SGN_NONE ? "uint" : "int") + std::to_string(bits);
    case H5T_STRING: return "string";
    case H5T_ENUM: return "enum";
    case H5T_COMPOUND: return "compound";
    case H5T_BITFIELD: return "bitfield";
    case H5T_OPAQUE: return "opaque";
    case H5T_REFERENCE: return "reference";
    case H5T_VLEN: return "vlen";
    case H5T_ARRAY: return "array";
    case H5T_TIME: return "time";
    default: return "unknown";
  }
}

template <class Signed, class Unsigned>
std::int64_t widen(const unsigned char* bytes, bool is_signed) {
  Signed s;
  Unsigned u;
  std::memcpy(&s, bytes, sizeof s);
  std::memcpy(&u, bytes, sizeof u);
  if (is_signed) return s;
  constexpr auto max = static_cast<std::uint64_t>(std::numeric_limits<std::int64_t>::max());
  return static_cast<std::uint64_t>(u) > max ? std::numeric_limits<std::int64_t>::max() : static_cast<std::int64_t>(u);
}

// A native integer of `size` bytes at `bytes`, widened (uint64 beyond int64 saturates).
inline bool read_integer(const unsigned char* bytes, std::size_t size, bool is_signed, std::int64_t& value) {
  switch (size) {
    case 1: value = widen<std::int8_t, std::uint8_t>(bytes, is_signed); return true;
    case 2: value = widen<std::int16_t, std::uint16_t>(bytes, is_signed); return true;
    case 4: value = widen<std::int32_t, std::uint32_t>(bytes, is_signed); return true;
    case 8: value = widen<std::int64_t, std::uint64_t>(bytes, is_signed); return true;
    default: return false;
  }
}

// Whether `path` ("infos/qpos") names a link, checking each level as H5Lexists requires.
inline bool link_exists(hid_t file, const std::string& path, const std::string& where) {
  for (std::size_t slash = path.find('/');; slash = path.find('/', slash + 1)) {
    const std::string prefix = path.substr(0, slash);
    const htri_t exists = H5Lexists(file, prefix.c_str(), H5P_DEFAULT);
    if (exists < 0) fail(where + "cannot look up " + prefix);
    if (exists == 0) return false;
    if (slash == std::string::npos) return true;
  }
}

// An opened dataset with its type and shape.
struct DatasetInfo {
  Handle dataset;
  Handle type;
  std::vector<hsize_t> dims;
  H5T_class_t type_class = H5T_NO_CLASS;
  std::size_t type_size = 0;
};

inline DatasetInfo open_dataset(hid_t file, const std::string& key, const std::string& where) {
  DatasetInfo info;
  info.dataset = Handle(H5Dopen2(file, key.c_str(), H5P_DEFAULT), H5Dclose, where + key + " is not a readable dataset");
  info.type = Handle(H5Dget_type(info.dataset.get()), H5Tclose, where + key + ": cannot read its dtype");
  info.type_class = H5Tget_class(info.type.get());
  info.type_size = H5Tget_size(info.type.get());
  if (info.type_class == H5T_NO_CLASS || info.type_size == 0) fail(where + key + ": cannot read its dtype");
  const Handle space(H5Dget_space(info.dataset.get()), H5Sclose, where + key + ": cannot read its shape");
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank < 0) fail(where + key + ": cannot read its shape");
  info.dims.resize(static_cast<std::size_t>(rank));
  if (rank > 0 && H5Sget_simple_extent_dims(space.get(), info.dims.data(), nullptr) < 0)
    fail(where + key + ": cannot read its shape");
  // No file holds 2^40 elements in one key; beyond it the dims are corrupt.
  hsize_t elements = 1;
  for (const hsize_t d : info.dims) {
    if (d != 0 && elements > (hsize_t{1} << 40) / d) throw Error(where + key + " has an implausible shape");
    elements *= d;
  }
  return info;
}

inline std::string shape_string(const std::vector<hsize_t>& dims) {
  std::string s = "(";
  for (std::size_t i = 0; i < dims.size(); ++i) s += (i ? ", " : "") + std::to_string(dims[i]);
  return s + (dims.size() == 1 ? ",)" : ")");
}

// Rank 2, or rank 1 / (N, 1) when `vector` (rewards, flags); returns (rows, cols).
inline std::pair<Eigen::Index, Eigen::Index> checked_shape(const DatasetInfo& info, const std::string& key,
                                                            const std::string& where, bool vector) {
  const auto& d = info.dims;
  if (vector) {
    if (d.size() == 1) return {static_cast<Eigen::Index>(d[0]), 1};
    if (d.size() == 2 && d[1] == 1) return {static_cast<Eigen::Index>(d[0]), 1};
    throw Error(where + key + " has shape " + shape_string(d) + ", expected (N,) or (N, 1)");
  }
  if (d.size() != 2)
    throw Error(where + key + " has rank " + std::to_string(d.size()) + " (shape " + shape_string(d) +
                "), expected 2: (N, width)");
  return {static_cast<Eigen::Index>(d[0]), static_cast<Eigen::Index>(d[1])};
}

template <class T>
hid_t native_type() {
  if constexpr (std::is_same_v<T, float>) return H5T_NATIVE_FLOAT;
  else return H5T_NATIVE_DOUBLE;
}

// Reads a float32/float64 key into S, converting; values must fit S.
template <class S>
DynamicRows<S> read_floats(const DatasetInfo& info, Eigen::Index rows, Eigen::Index cols, const std::string& key,
                           const std::string& where) {
  if (info.type_class != H5T_FLOAT || (info.type_size != 4 && info.type_size != 8))
    throw Error(where + key + " has dtype " + dtype_name(info.type.get()) + ", expected float32 or float64");
  try {
    DynamicRows<S> out(rows, cols);
    if (info.type_size == sizeof(S)) {
      check(H5Dread(info.dataset.get(), native_type<S>(), H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()),
            where + "cannot read " + key);
      return out;
    }
    const auto read_as = [&](auto tag) {
      using F = decltype(tag);
      std::vector<F> values(static_cast<std::size_t>(rows * cols));
      check(H5Dread(info.dataset.get(), native_type<F>(), H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()),
            where + "cannot read " + key);
      for (std::size_t i = 0; i < values.size(); ++i) {
        const F v = values[i];
        if (std::isfinite(v) && !std::isfinite(static_cast<S>(v)))
          throw Error(where + key + " holds " + std::to_string(v) + ", which does not fit the dataset's scalar type");
        out.data()[i] = static_cast<S>(v);
      }
    };
    if (info.type_size == 4) read_as(float{});
    else read_as(double{});
    return out;
  } catch (const std::bad_alloc&) {
    throw Error(where + key + ": cannot allocate " + std::to_string(rows) + " x " + std::to_string(cols) + " values");
  }
}

// The native integer type of `size` bytes, or H5I_INVALID_HID.
inline hid_t native_integer(std::size_t size, bool is_signed) {
  switch (size) {
    case 1: return is_signed ? H5T_NATIVE_INT8 : H5T_NATIVE_UINT8;
    case 2: return is_signed ? H5T_NATIVE_INT16 : H5T_NATIVE_UINT16;
    case 4: return is_signed ? H5T_NATIVE_INT32 : H5T_NATIVE_UINT32;
    case 8: return is_signed ? H5T_NATIVE_INT64 : H5T_NATIVE_UINT64;
    default: return H5I_INVALID_HID;
  }
}

// h5py's bool: an enum FALSE = 0, TRUE = 1 over `base`, an integer type of `size` bytes in
// native byte order (the file type H5T_STD_I8LE has one byte, so its order does not matter).
inline Handle bool_enum(hid_t base, std::size_t size, const std::string& what) {
  Handle type(H5Tenum_create(base), H5Tclose, what);
  std::vector<unsigned char> value(size, 0);
  check(H5Tenum_insert(type.get(), "FALSE", value.data()), what);
  const std::int64_t one = 1;  // 1 in the native integer of `size` bytes (little- or big-endian host)
  std::memcpy(value.data(), reinterpret_cast<const unsigned char*>(&one) +
                                (std::endian::native == std::endian::big ? 8 - size : 0), size);
  check(H5Tenum_insert(type.get(), "TRUE", value.data()), what);
  return type;
}

// terminals / timeouts: h5py's bool enum (FALSE=0, TRUE=1) or an integer type holding 0/1.
inline Flags read_flags(const DatasetInfo& info, Eigen::Index rows, const std::string& key, const std::string& where) {
  const std::string unsupported = where + key + " has dtype " + dtype_name(info.type.get()) +
                                  ", expected bool or an integer type";
  if (info.type_class != H5T_ENUM && info.type_class != H5T_INTEGER) throw Error(unsupported);
  // The file's enum is inspected member by member and read through an enum of our own
  // (H5Tget_native_type on a damaged enum can crash HDF5 1.10).
  const Handle base = info.type_class == H5T_ENUM
                          ? Handle(H5Tget_super(info.type.get()), H5Tclose, where + key + ": cannot read its enum base type")
                          : Handle(H5Tcopy(info.type.get()), H5Tclose, where + key + ": cannot read its dtype");
  if (H5Tget_class(base.get()) != H5T_INTEGER)
    throw Error(where + key + " is an enum over " + dtype_name(base.get()) + ", expected h5py's bool");
  const std::size_t size = H5Tget_size(base.get());
  const bool is_signed = H5Tget_sign(base.get()) != H5T_SGN_NONE;
  const hid_t integer = native_integer(size, is_signed);
  if (integer < 0) throw Error(unsupported);
  Handle memory_type;
  if (info.type_class == H5T_ENUM) {
    // h5py's bool: exactly FALSE = 0 and TRUE = 1.
    const Handle native_base(H5Tget_native_type(base.get(), H5T_DIR_ASCEND), H5Tclose, where + key + ": unsupported dtype");
    const int members = H5Tget_nmembers(info.type.get());
    bool is_bool = members == 2;
    for (int m = 0; is_bool && m < members; ++m) {
      char* name = H5Tget_member_name(info.type.get(), static_cast<unsigned>(m));
      std::vector<unsigned char> value(size);
      std::int64_t v = -1;
      const bool ok = name != nullptr &&
                      H5Tget_member_value(info.type.get(), static_cast<unsigned>(m), value.data()) >= 0 &&
                      H5Tconvert(base.get(), native_base.get(), 1, value.data(), nullptr, H5P_DEFAULT) >= 0 &&
                      read_integer(value.data(), size, is_signed, v);
      const std::string member = name != nullptr ? name : "";
      if (name != nullptr) H5free_memory(name);
      is_bool = ok && ((member == "FALSE" && v == 0) || (member == "TRUE" && v == 1));
    }
    if (!is_bool) throw Error(where + key + " is an enum other than h5py's bool {FALSE: 0, TRUE: 1}");
    memory_type = bool_enum(integer, size, where + key + ": cannot create the bool type");
  } else {
    memory_type = Handle(H5Tcopy(integer), H5Tclose, where + key + ": cannot create a memory type");
  }
  std::vector<unsigned char> bytes;
  try {
    bytes.resize(static_cast<std::size_t>(rows) * size);
  } catch (const std::bad_alloc&) {
    throw Error(where + key + ": cannot allocate " + std::to_string(rows) + " flags");
  }
  check(H5Dread(info.dataset.get(), memory_type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, bytes.data()),
        where + "cannot read " + key);
  Flags flags(rows);
  for (Eigen::Index i = 0; i < rows; ++i) {
    std::int64_t v = 0;
    read_integer(bytes.data() + static_cast<std::size_t>(i) * size, size, is_signed, v);
    if (v != 0 && v != 1)
      throw Error(where + key + "[" + std::to_string(i) + "] is " + std::to_string(v) + ", expected 0 or 1");
    flags[i] = v == 1;
  }
  return flags;
}

inline bool valid_metadata_key(const std::string& key) {
  if (key.empty() || key.front() == '/' || key.back() == '/' || key.find("//") != std::string::npos) return false;
  for (std::size_t begin = 0; begin <= key.size();) {
    const std::size_t end = std::min(key.find('/', begin), key.size());
    const std::string part = key.substr(begin, end - begin);
    if (part == "." || part == "..") return false;
    begin = end + 1;
  }
  return key.find('\0') == std::string::npos;
}

class Writer {
 public:
  Writer(hid_t file, const D4rlWriteOptions& options, std::string where)
      : file_(file), options_(options), where_(std::move(where)) {
    lcpl_ = Handle(H5Pcreate(H5P_LINK_CREATE), H5Pclose, where_ + "cannot create a property list");
    check(H5Pset_create_intermediate_group(lcpl_.get(), 1), where_ + "cannot create a property list");
  }

  // A row-major (rows, cols) array, or (rows,) when `vector`.
  template <class S>
  void floats(const std::string& key, const S* data, Eigen::Index rows, Eigen::Index cols, bool vector) {
    const std::size_t count = static_cast<std::size_t>(rows * cols);
    if (options_.precision == FloatPrecision::Float32 && !std::is_same_v<S, float>) {
      std::vector<float> values(count);
      for (std::size_t i = 0; i < count; ++i) {
        if (std::abs(data[i]) > static_cast<S>(FLT_MAX))
          throw Error(where_ + key + " holds " + std::to_string(data[i]) + ", which does not fit in float32");
        values[i] = static_cast<float>(data[i]);
      }
      array(key, H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, values.data(), rows, cols, vector);
    } else if (options_.precision == FloatPrecision::Float64 && !std::is_same_v<S, double>) {
      std::vector<double> values(data, data + count);
      array(key, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, values.data(), rows, cols, vector);
    } else if constexpr (std::is_same_v<S, float>) {
      array(key, H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, data, rows, cols, vector);
    } else {
      array(key, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, data, rows, cols, vector);
    }
  }

  // numpy bool as h5py stores it: an enum over int8, FALSE = 0, TRUE = 1.
  void flags(const std::string& key, const Flags& values) {
    const Handle file_type = bool_enum(H5T_STD_I8LE, 1, where_ + "cannot create the bool type");
    const Handle memory_type = bool_enum(H5T_NATIVE_INT8, 1, where_ + "cannot create the bool type");
    std::vector<std::int8_t> bytes(static_cast<std::size_t>(values.size()));
    for (Eigen::Index i = 0; i < values.size(); ++i) bytes[static_cast<std::size_t>(i)] = values[i] ? 1 : 0;
    array(key, file_type.get(), memory_type.get(), bytes.data(), values.size(), 1, true);
  }

  void metadata(const std::string& key, const MetadataValue& value) {
    const std::string name = "metadata/" + key;
    if (!valid_metadata_key(key)) throw Error(where_ + "invalid metadata key \"" + key + "\"");
    const Handle space(H5Screate(H5S_SCALAR), H5Sclose, where_ + name + ": cannot create a dataspace");
    if (const auto* text = std::get_if<std::string>(&value)) {
      if (text->find('\0') != std::string::npos) throw Error(where_ + name + ": the string holds a NUL byte");
      // As h5py 3 stores a Python str: a variable-length UTF-8 string.
      const Handle type(H5Tcopy(H5T_C_S1), H5Tclose, where_ + name + ": cannot create a string type");
      check(H5Tset_size(type.get(), H5T_VARIABLE), where_ + name + ": cannot create a string type");
      check(H5Tset_cset(type.get(), H5T_CSET_UTF8), where_ + name + ": cannot create a string type");
      const char* pointer = text->c_str();
      scalar(name, type.get(), type.get(), space.get(), &pointer);
    } else if (const auto* integer = std::get_if<std::int64_t>(&value)) {
      scalar(name, H5T_STD_I64LE, H5T_NATIVE_INT64, space.get(), integer);
    } else {
      scalar(name, H5T_IEEE_F64LE, H5T_NATIVE_DOUBLE, space.get(), &std::get<double>(value));
    }
  }

 private:
  void array(const std::string& key, hid_t file_type, hid_t memory_type, const void* data, Eigen::Index rows,
             Eigen::Index cols, bool vector) {
    const int rank = vector ? 1 : 2;
    const hsize_t dims[2] = {static_cast<hsize_t>(rows), static_cast<hsize_t>(cols)};
    const Handle space(H5Screate_simple(rank, dims, nullptr), H5Sclose, where_ + key + ": cannot create a dataspace");
    const Handle dcpl = dataset_properties(key);
    if (rows > 0 && cols > 0) {  // chunks of up to 64 Ki values, whole rows, gzip
      const hsize_t chunk_rows = std::clamp<hsize_t>(hsize_t{65536} / dims[1], 1, dims[0]);
      const hsize_t chunk[2] = {chunk_rows, dims[1]};
      check(H5Pset_chunk(dcpl.get(), rank, chunk), where_ + key + ": cannot set chunking");
      check(H5Pset_deflate(dcpl.get(), static_cast<unsigned>(options_.gzip_level)), where_ + key + ": cannot set gzip");
    }
    Handle dataset(H5Dcreate2(file_, key.c_str(), file_type, space.get(), lcpl_.get(), dcpl.get(), H5P_DEFAULT),
                   H5Dclose, where_ + "cannot create " + key);
    if (rows > 0 && cols > 0)
      check(H5Dwrite(dataset.get(), memory_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), where_ + "cannot write " + key);
    dataset.close(where_ + "cannot write " + key);
  }

  // No modification times in dataset headers, as h5py writes them.
  Handle dataset_properties(const std::string& key) {
    Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose, where_ + key + ": cannot create a property list");
    check(H5Pset_obj_track_times(dcpl.get(), 0), where_ + key + ": cannot set a property");
    return dcpl;
  }

  void scalar(const std::string& name, hid_t file_type, hid_t memory_type, hid_t space, const void* data) {
    const Handle dcpl = dataset_properties(name);
    Handle dataset(H5Dcreate2(file_, name.c_str(), file_type, space, lcpl_.get(), dcpl.get(), H5P_DEFAULT),
                   H5Dclose, where_ + "cannot create " + name);
    check(H5Dwrite(dataset.get(), memory_type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data), where_ + "cannot write " + name);
    dataset.close(where_ + "cannot write " + name);
  }

  hid_t file_;
  D4rlWriteOptions options_;
  std::string where_;
  Handle lcpl_;
};

inline Handle open_file(const std::filesystem::path& path, const std::string& where) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw Error(where + "no such file (or not a regular file)");
  return Handle(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, where + "not a readable HDF5 file");
}

inline void read_metadata_group(hid_t group, const std::string& prefix, int depth, D4rlMetadata& out,
                                const std::string& where) {
  if (depth > 16) return;  // hard links can make cycles
  H5G_info_t info{};
  check(H5Gget_info(group, &info), where + "cannot list metadata/" + prefix);
  for (hsize_t i = 0; i < info.nlinks; ++i) {
    const ssize_t length = H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, nullptr, 0, H5P_DEFAULT);
    if (length < 0) fail(where + "cannot list metadata/" + prefix);
    std::string name(static_cast<std::size_t>(length) + 1, '\0');
    if (H5Lget_name_by_idx(group, ".", H5_INDEX_NAME, H5_ITER_INC, i, name.data(), name.size(), H5P_DEFAULT) < 0)
      fail(where + "cannot list metadata/" + prefix);
    name.resize(static_cast<std::size_t>(length));
    const std::string key = prefix + name;
    const hid_t object_id = H5Oopen(group, name.c_str(), H5P_DEFAULT);
    if (object_id < 0) {  // a dangling link: nothing to report
      H5Eclear2(H5E_DEFAULT);
      continue;
    }
    const Handle object(object_id, H5Oclose, where + "cannot open metadata/" + key);
    const H5I_type_t kind = H5Iget_type(object.get());
    if (kind == H5I_GROUP) {
      read_metadata_group(object.get(), key + "/", depth + 1, out, where);
      continue;
    }
    if (kind != H5I_DATASET) continue;
    const Handle type(H5Dget_type(object.get()), H5Tclose, where + "metadata/" + key + ": cannot read its dtype");
    const Handle space(H5Dget_space(object.get()), H5Sclose, where + "metadata/" + key + ": cannot read its shape");
    if (H5Sget_simple_extent_type(space.get()) != H5S_SCALAR) continue;  // arrays (policy weights): not metadata
    const std::string what = where + "cannot read metadata/" + key;
    switch (H5Tget_class(type.get())) {
      case H5T_STRING: {
        const htri_t variable = H5Tis_variable_str(type.get());
        if (variable < 0) fail(what);
        if (variable > 0) {
          const Handle memory(H5Tcopy(H5T_C_S1), H5Tclose, what);
          check(H5Tset_size(memory.get(), H5T_VARIABLE), what);
          check(H5Tset_cset(memory.get(), H5Tget_cset(type.get())), what);
          char* text = nullptr;
          check(H5Dread(object.get(), memory.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, &text), what);
          out[key] = std::string(text != nullptr ? text : "");
          if (text != nullptr) H5free_memory(text);
        } else {
          const std::size_t size = H5Tget_size(type.get());
          if (size == 0 || size > (std::size_t{1} << 20)) fail(what);
          std::string text(size, '\0');
          check(H5Dread(object.get(), type.get(), H5S_ALL, H5S_ALL, H5P_DEFAULT, text.data()), what);
          text.resize(std::min(text.find('\0'), text.size()));
          if (H5Tget_strpad(type.get()) == H5T_STR_SPACEPAD)
            text.erase(text.find_last_not_of(' ') == std::string::npos ? 0 : text.find_last_not_of(' ') + 1);
          out[key] = text;
        }
        break;
      }
      case H5T_INTEGER: {
        std::int64_t value = 0;
        check(H5Dread(object.get(), H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &value), what);
        out[key] = value;
        break;
      }
      case H5T_FLOAT: {
        double value = 0;
        check(H5Dread(object.get(), H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, &value), what);
        out[key] = value;
        break;
      }
      default: break;  // other scalars (bools, compounds): not represented
    }
  }
}

}  // namespace hdf5

template <class S>
void write_d4rl_hdf5(const std::filesystem::path& path, const OfflineDataset<S>& dataset,
                     const D4rlMetadata& metadata = {}, const D4rlWriteOptions& options = {}) {
  const std::string where = path.string() + ": ";
  if (options.gzip_level < 0 || options.gzip_level > 9)
    throw Error(where + "gzip_level " + std::to_string(options.gzip_level) + " is outside 0..9");
  for (const auto& [key, value] : metadata)
    if (!hdf5::valid_metadata_key(key)) throw Error(where + "invalid metadata key \"" + key + "\"");
  const hdf5::ErrorPrintingOff quiet;
  if (H5Zfilter_avail(H5Z_FILTER_DEFLATE) <= 0) throw Error(where + "this HDF5 library has no gzip filter");
  replace_file(path, [&](const std::filesystem::path& temporary) {
    hdf5::Handle file(H5Fcreate(temporary.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose,
                      where + "cannot create " + temporary.string());
    {
      hdf5::Writer writer(file.get(), options, where);
      const auto n = dataset.size();
      writer.floats("observations", dataset.observations().data(), n, dataset.obs_dim(), false);
      writer.floats("actions", dataset.actions().data(), n, dataset.act_dim(), false);
      if (dataset.has_next_observations())
        writer.floats("next_observations", dataset.next_observations().data(), n, dataset.obs_dim(), false);
      writer.floats("rewards", dataset.rewards().data(), n, 1, true);
      writer.flags("terminals", dataset.terminals());
      writer.flags("timeouts", dataset.timeouts());
      if (dataset.has_qpos()) writer.floats("infos/qpos", dataset.qpos().data(), n, dataset.qpos().cols(), false);
      if (dataset.has_qvel()) writer.floats("infos/qvel", dataset.qvel().data(), n, dataset.qvel().cols(), false);
      for (const auto& [key, value] : metadata) writer.metadata(key, value);
    }
    file.close(where + "cannot finish writing " + temporary.string());
  });
}

template <class S = float>
OfflineDataset<S> read_d4rl_hdf5(const std::filesystem::path& path) {
  const std::string where = path.string() + ": ";
  const hdf5::ErrorPrintingOff quiet;
  const hdf5::Handle file = hdf5::open_file(path, where);
  const auto require = [&](const std::string& key) {
    if (!hdf5::link_exists(file.get(), key, where)) throw Error(where + "missing key " + key);
    return hdf5::open_dataset(file.get(), key, where);
  };
  const auto optional = [&](const std::string& key) -> std::optional<hdf5::DatasetInfo> {
    if (!hdf5::link_exists(file.get(), key, where)) return std::nullopt;
    return hdf5::open_dataset(file.get(), key, where);
  };

  // Every shape first, so a mismatch is reported before anything large is read.
  const auto observations = require("observations");
  const auto actions = require("actions");
  const auto rewards = require("rewards");
  const auto terminals = require("terminals");
  const auto timeouts = require("timeouts");
  const auto next_observations = optional("next_observations");
  const auto qpos = optional("infos/qpos");
  const auto qvel = optional("infos/qvel");

  const auto [n, obs_dim] = hdf5::checked_shape(observations, "observations", where, false);
  const auto [action_rows, act_dim] = hdf5::checked_shape(actions, "actions", where, false);
  detail::check_rows(action_rows, n, where, "actions");
  detail::check_rows(hdf5::checked_shape(rewards, "rewards", where, true).first, n, where, "rewards");
  detail::check_rows(hdf5::checked_shape(terminals, "terminals", where, true).first, n, where, "terminals");
  detail::check_rows(hdf5::checked_shape(timeouts, "timeouts", where, true).first, n, where, "timeouts");
  if (next_observations) {
    const auto [rows, cols] = hdf5::checked_shape(*next_observations, "next_observations", where, false);
    detail::check_rows(rows, n, where, "next_observations");
    if (cols != obs_dim)
      throw Error(where + "next_observations has " + std::to_string(cols) + " columns, observations " +
                  std::to_string(obs_dim));
  }
  Eigen::Index qpos_dim = 0, qvel_dim = 0;
  if (qpos) {
    Eigen::Index rows = 0;
    std::tie(rows, qpos_dim) = hdf5::checked_shape(*qpos, "infos/qpos", where, false);
    detail::check_rows(rows, n, where, "infos/qpos");
  }
  if (qvel) {
    Eigen::Index rows = 0;
    std::tie(rows, qvel_dim) = hdf5::checked_shape(*qvel, "infos/qvel", where, false);
    detail::check_rows(rows, n, where, "infos/qvel");
  }

  DatasetArrays<S> arrays;
  arrays.observations = hdf5::read_floats<S>(observations, n, obs_dim, "observations", where);
  arrays.actions = hdf5::read_floats<S>(actions, n, act_dim, "actions", where);
  arrays.rewards = hdf5::read_floats<S>(rewards, n, 1, "rewards", where).col(0);
  arrays.terminals = hdf5::read_flags(terminals, n, "terminals", where);
  arrays.timeouts = hdf5::read_flags(timeouts, n, "timeouts", where);
  if (next_observations)
    arrays.next_observations = hdf5::read_floats<S>(*next_observations, n, obs_dim, "next_observations", where);
  if (qpos) {
    arrays.qpos = hdf5::read_floats<S>(*qpos, n, qpos_dim, "infos/qpos", where);
    detail::check_finite(*arrays.qpos, where, "infos/qpos");  // named by its key, not the field
  }
  if (qvel) {
    arrays.qvel = hdf5::read_floats<S>(*qvel, n, qvel_dim, "infos/qvel", where);
    detail::check_finite(*arrays.qvel, where, "infos/qvel");
  }
  return OfflineDataset<S>(std::move(arrays), where);
}

inline D4rlMetadata read_d4rl_metadata(const std::filesystem::path& path) {
  const std::string where = path.string() + ": ";
  const hdf5::ErrorPrintingOff quiet;
  const hdf5::Handle file = hdf5::open_file(path, where);
  D4rlMetadata metadata;
  if (!hdf5::link_exists(file.get(), "metadata", where)) return metadata;
  const hdf5::Handle group(H5Gopen2(file.get(), "metadata", H5P_DEFAULT), H5Gclose, where + "metadata is not a group");
  hdf5::read_metadata_group(group.get(), "", 0, metadata, where);
  return metadata;
}

}  // namespace gcrl::data
