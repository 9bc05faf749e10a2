#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "../file_helpers.hpp"
#include "gcrl/nn/checkpoint.hpp"
#include "gcrl/nn/mlp_policy.hpp"

using namespace gcrl;
using namespace gcrl::nn;

namespace {

std::filesystem::path temp_file(const std::string& name) { return testing::temp_file("gcrl_test_checkpoint", name); }
using testing::error_of;
using testing::read_bytes;
using testing::write_bytes;

using SmallPolicy = MlpPolicy<float, 2, 2, 9, 16, 8>;

}  // namespace

TEST_CASE("safetensors: round trip of tensors of several dtypes and metadata") {
  const auto path = temp_file("roundtrip.safetensors");
  SafetensorsWriter writer;
  writer.add("a", {2, 3}, std::vector<float>{1, 2, 3, 4, 5, 6});
  writer.add("b.c", {1}, std::vector<double>{-0.5});
  writer.add("steps", {}, std::vector<std::int64_t>{42});
  writer.add("empty", {0}, std::vector<std::uint64_t>{});
  writer.add_metadata("format", "gcrl \"test\"\n");
  writer.save(path);
  CHECK_FALSE(std::filesystem::exists(path.string() + ".tmp"));
  const auto bytes = read_bytes(path);
  CHECK(bytes.size() % 8 == 0);  // header padded: data section 8-byte aligned

  auto file = SafetensorsFile::load(path);
  CHECK(file.metadata("format") == "gcrl \"test\"\n");
  std::vector<float> a(6);
  file.read<float>("a", {2, 3}, a);
  CHECK(a[5] == 6.0f);
  CHECK(file.read_vector<double>("b.c")[0] == -0.5);
  CHECK(file.read_vector<std::int64_t>("steps")[0] == 42);
  CHECK_THROWS_WITH_AS(file.require_all_consumed(), doctest::Contains("'empty'"), gcrl::Error);
  CHECK(file.read_vector<std::uint64_t>("empty").empty());
  file.require_all_consumed();
  CHECK(error_of([&] { file.read<float>("a", {3, 2}, a); }).find("shape [2, 3] in the file, expected [3, 2]") !=
        std::string::npos);
  CHECK(error_of([&] { file.read_vector<float>("b.c"); }).find("stored as F64, expected F32") != std::string::npos);
}

TEST_CASE("safetensors: a file PyTorch-style tools write (spaces, any order) reads") {
  const auto path = temp_file("handmade.safetensors");
  std::string header = R"({"w": {"dtype": "F32", "shape": [2], "data_offsets": [4, 12]}, "x": {"dtype":"U8","shape":[4],"data_offsets":[0,4]}})";
  std::uint64_t size = header.size();
  std::string bytes(reinterpret_cast<const char*>(&size), 8);
  bytes += header;
  bytes += std::string("\x01\x02\x03\x04", 4);
  float values[2] = {1.5f, -2.0f};
  bytes += std::string(reinterpret_cast<const char*>(values), 8);
  write_bytes(path, bytes);
  auto file = SafetensorsFile::load(path);
  CHECK(file.read_vector<float>("w")[1] == -2.0f);
  CHECK(file.read_vector<std::uint8_t>("x")[3] == 4);
}

TEST_CASE("safetensors: truncated and corrupted files are refused with a clear error, never a crash") {
  const auto good = temp_file("good.safetensors");
  Rng rng(0);
  SmallPolicy policy(rng);
  save_weights(good, policy);
  const auto bytes = read_bytes(good);
  const auto bad = temp_file("bad.safetensors");

  // Every truncation point: a clear gcrl::Error each time.
  for (std::size_t cut : {std::size_t(0), std::size_t(4), std::size_t(8), std::size_t(20), bytes.size() / 2,
                          bytes.size() - 1}) {
    write_bytes(bad, bytes.substr(0, cut));
    INFO("cut at ", cut);
    CHECK_THROWS_AS(SafetensorsFile::load(bad), gcrl::Error);
  }
  // Flipping bytes of the header: refused or, if still valid JSON with the same layout, loaded.
  std::uint64_t header_size = 0;
  std::memcpy(&header_size, bytes.data(), 8);
  int refused = 0;
  for (std::size_t i = 8; i < 8 + header_size; i += 7) {
    auto corrupt = bytes;
    corrupt[i] = char(corrupt[i] ^ 0x5a);
    write_bytes(bad, corrupt);
    try {
      SmallPolicy other(rng);
      load_weights(bad, other);
    } catch (const gcrl::Error&) {
      ++refused;
    }
  }
  CHECK(refused > 0);
  // A huge header length.
  auto huge = bytes;
  const std::uint64_t big = std::uint64_t(1) << 40;
  std::memcpy(huge.data(), &big, 8);
  write_bytes(bad, huge);
  CHECK_THROWS_WITH_AS(SafetensorsFile::load(bad), doctest::Contains("truncated or corrupt"), gcrl::Error);
  CHECK_THROWS_WITH_AS(SafetensorsFile::load(temp_file("does-not-exist")), doctest::Contains("cannot open"),
                       gcrl::Error);
}

TEST_CASE("checkpoint: a policy's weights round-trip; another model's file is refused, naming the tensor") {
  Rng rng(1);
  SmallPolicy a(rng), b(rng);
  CHECK(a.parameters().values()[0] != b.parameters().values()[0]);
  const auto path = temp_file("policy.safetensors");
  save_weights(path, a);
  load_weights(path, b);
  CHECK(std::equal(a.parameters().values().begin(), a.parameters().values().end(), b.parameters().values().begin()));

  // Wrong hidden width: the first tensor that differs is named with both shapes.
  MlpPolicy<float, 2, 2, 9, 32, 8> wider(rng);
  const auto before = wider.parameters().values()[0];
  const auto message = error_of([&] { load_weights(path, wider); });
  CHECK(message.find("'net.0.weight' has shape [16, 4] in the file, expected [32, 4]") != std::string::npos);
  CHECK(wider.parameters().values()[0] == before);  // a failed load changes nothing

  // A file with one tensor more than the model: the extra tensor is named.
  SafetensorsWriter extra;
  write_parameters(extra, a.parameters());
  extra.add("head.bias", {2}, std::vector<float>{0, 0});
  extra.save(path.string() + ".extra");
  CHECK(error_of([&] { load_weights(path.string() + ".extra", b); }).find("does not have: 'head.bias'") !=
        std::string::npos);
  // A file lacking one of the model's tensors: the missing tensor is named.
  SafetensorsWriter partial;
  for (const auto& tensor : a.parameters().tensors())
    if (tensor.name != "net.4.bias") partial.add(tensor.name, tensor.shape, a.parameters().value_of(tensor));
  partial.save(path.string() + ".partial");
  CHECK(error_of([&] { load_weights(path.string() + ".partial", b); }).find("'net.4.bias' of shape [9] is missing") !=
        std::string::npos);
  // Same shapes in double: the dtype is named.
  MlpPolicy<double, 2, 2, 9, 16, 8> in_double(rng);
  CHECK(error_of([&] { load_weights(path, in_double); }).find("stored as F32, expected F64") != std::string::npos);
}
