#include <doctest/doctest.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "../file_helpers.hpp"
#include "gcrl/data/normalized_score.hpp"
#include "gcrl/data/offline_dataset.hpp"
#if GCRL_TEST_HDF5
#include "gcrl/data/d4rl_hdf5.hpp"
#endif

using namespace gcrl;
using namespace gcrl::data;

namespace {

using testing::error_of;

bool contains(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

using Matrix = DynamicRows<float>;
using Vector = DynamicVector<float>;

// rows 0..3 end by terminal, 4..6 by timeout, 7..8 incomplete; reward of row i is i + 1.
OfflineDataset<float> small_dataset(bool next_observations = true) {
  OfflineDatasetBuilder<float> builder({.obs_dim = 3, .act_dim = 2, .next_observations = next_observations,
                                        .qpos_dim = 2, .qvel_dim = 1});
  for (int i = 0; i < 9; ++i) {
    const Eigen::Vector3f observation(float(i), float(-i), 0.5f * float(i));
    const Eigen::Vector2f action(0.25f * float(i), -0.125f);
    builder.add_transition(observation, action, float(i + 1),
                           next_observations ? Vector((observation.array() + 1.0f).matrix()) : Vector{}, i == 3, i == 6,
                           Eigen::Vector2f(float(i), 2.0f), Vector::Constant(1, -float(i)));
  }
  return builder.build();
}

}  // namespace

TEST_CASE("offline dataset: episode boundaries and returns follow D4RL's rule") {
  const auto dataset = small_dataset();
  CHECK(dataset.size() == 9);
  CHECK(dataset.obs_dim() == 3);
  CHECK(dataset.act_dim() == 2);
  CHECK(dataset.qpos().cols() == 2);
  const auto episodes = dataset.episodes();
  REQUIRE(episodes.size() == 3);
  CHECK(episodes[0].begin == 0);
  CHECK(episodes[0].end == 4);
  CHECK(episodes[0].ended_by == EpisodeEnd::Terminal);
  CHECK(episodes[0].episode_return == 1 + 2 + 3 + 4);
  CHECK(episodes[1].begin == 4);
  CHECK(episodes[1].end == 7);
  CHECK(episodes[1].ended_by == EpisodeEnd::Timeout);
  CHECK(episodes[1].episode_return == 5 + 6 + 7);
  CHECK(episodes[2].begin == 7);
  CHECK(episodes[2].end == 9);
  CHECK(episodes[2].length() == 2);
  CHECK_FALSE(episodes[2].complete());
  CHECK(episodes[2].episode_return == 8 + 9);

  // Both flags on one row end one episode (terminal wins the label); no tail when the last
  // row ends an episode; an empty dataset has no episodes.
  DatasetArrays<float> arrays;
  arrays.observations = Matrix::Zero(3, 1);
  arrays.actions = Matrix::Zero(3, 1);
  arrays.rewards = Vector::Ones(3);
  arrays.terminals = (Flags(3) << false, true, false).finished();
  arrays.timeouts = (Flags(3) << false, true, true).finished();
  const auto both = OfflineDataset<float>(arrays).episodes();
  REQUIRE(both.size() == 2);
  CHECK(both[0].end == 2);
  CHECK(both[0].ended_by == EpisodeEnd::Terminal);
  CHECK(both[1].ended_by == EpisodeEnd::Timeout);
  CHECK(both[1].end == 3);
  CHECK(OfflineDatasetBuilder<float>({.obs_dim = 1, .act_dim = 1}).build().episodes().empty());
}

TEST_CASE("offline dataset: builder appends whole episodes and refuses what does not fit") {
  OfflineDatasetBuilder<float> builder({.obs_dim = 2, .act_dim = 1, .next_observations = false});
  const Matrix observations = (Matrix(3, 2) << 1, 2, 3, 4, 5, 6).finished();
  const Matrix actions = (Matrix(3, 1) << 0.1f, 0.2f, 0.3f).finished();
  const Vector rewards = (Vector(3) << 1, 2, 3).finished();
  builder.add_episode(observations, actions, rewards, Matrix{}, EpisodeEnd::Timeout);
  builder.add_episode(observations.topRows(2), actions.topRows(2), rewards.head(2), Matrix{}, EpisodeEnd::Incomplete);
  CHECK_FALSE(builder.at_episode_boundary());
  // A new episode while the previous has no end flag would merge the two: refused.
  CHECK(contains(error_of([&] { builder.add_episode(observations, actions, rewards, Matrix{}, EpisodeEnd::Terminal); }),
                 "has no terminal or timeout flag"));
  // A transition continues the open episode.
  builder.add_transition(Eigen::Vector2f(7, 8), Eigen::Matrix<float, 1, 1>(0.4f), 4.0f, Vector{}, true, false);
  CHECK(builder.size() == 6);

  // Validation names the field; a failed episode adds nothing.
  CHECK(contains(error_of([&] { builder.add_transition(Eigen::Vector3f::Zero(), Eigen::Matrix<float, 1, 1>(0), 0.0f, Vector{}, false, false); }),
                 "observation has 3 values, expected 2"));
  CHECK(contains(error_of([&] { builder.add_transition(Eigen::Vector2f::Zero(), Eigen::Vector2f::Zero(), 0.0f, Vector{}, false, false); }),
                 "action has 2 values, expected 1"));
  CHECK(contains(error_of([&] { builder.add_transition(Eigen::Vector2f::Zero(), Eigen::Matrix<float, 1, 1>(0), 0.0f, Eigen::Vector2f::Zero(), false, false); }),
                 "next_observation has 2 values, expected 0"));
  CHECK(contains(error_of([&] { builder.add_transition(Eigen::Vector2f::Zero(), Eigen::Matrix<float, 1, 1>(0), NAN, Vector{}, false, false); }),
                 "reward is not finite"));
  CHECK(contains(error_of([&] { builder.add_transition(Eigen::Vector2f(0, INFINITY), Eigen::Matrix<float, 1, 1>(0), 0.0f, Vector{}, false, false); }),
                 "observation[1] is not finite"));
  Matrix bad = observations;
  bad(2, 0) = NAN;
  CHECK(contains(error_of([&] { builder.add_episode(bad, actions, rewards, Matrix{}, EpisodeEnd::Terminal); }),
                 "transition 8: observation[0] is not finite"));
  CHECK(contains(error_of([&] { builder.add_episode(observations, actions.topRows(2), rewards, Matrix{}, EpisodeEnd::Terminal); }),
                 "actions has 2 rows, observations 3"));
  CHECK(builder.size() == 6);

  const auto dataset = builder.build();
  CHECK(builder.size() == 0);
  CHECK_FALSE(dataset.has_next_observations());
  CHECK(contains(error_of([&] { (void)dataset.next_observations(); }), "no next_observations"));
  CHECK(dataset.observations()(4, 1) == 4.0f);
  CHECK(dataset.observations()(5, 0) == 7.0f);
  const auto episodes = dataset.episodes();
  REQUIRE(episodes.size() == 2);
  CHECK(episodes[0].ended_by == EpisodeEnd::Timeout);
  CHECK(episodes[1].length() == 3);
  CHECK(episodes[1].episode_return == doctest::Approx(7.0));

  // Compile-time-width views check the width once.
  CHECK(dataset.observations_as<2>()(5, 1) == 8.0f);
  CHECK(dataset.actions_as<1>()(5) == 0.4f);
  CHECK(contains(error_of([&] { (void)dataset.observations_as<3>(); }), "observations has 2 columns, expected 3"));
}

TEST_CASE("offline dataset: arrays are validated with the field named") {
  const auto valid = [] {
    DatasetArrays<float> a;
    a.observations = Matrix::Zero(1000, 4);
    a.actions = Matrix::Zero(1000, 2);
    a.rewards = Vector::Zero(1000);
    a.terminals = Flags::Constant(1000, false);
    a.timeouts = Flags::Constant(1000, false);
    return a;
  };
  const auto construct = [](const DatasetArrays<float>& arrays) { (void)OfflineDataset<float>(arrays); };
  CHECK_NOTHROW(construct(valid()));
  auto a = valid();
  a.actions = Matrix::Zero(999, 2);
  CHECK(contains(error_of([&] { construct(a); }), "actions has 999 rows, observations 1000"));
  a = valid();
  a.timeouts = Flags::Constant(3, false);
  CHECK(contains(error_of([&] { construct(a); }), "timeouts has 3 rows, observations 1000"));
  a = valid();
  a.next_observations = Matrix::Zero(1000, 5);
  CHECK(contains(error_of([&] { construct(a); }), "next_observations has 5 columns, observations 4"));
  a = valid();
  a.qvel = Matrix::Zero(10, 3);
  CHECK(contains(error_of([&] { construct(a); }), "qvel has 10 rows"));
  a = valid();
  a.rewards[17] = NAN;
  CHECK(contains(error_of([&] { construct(a); }), "rewards[17] is nan"));
  a = valid();
  a.observations(3, 2) = -INFINITY;
  CHECK(contains(error_of([&] { construct(a); }), "observations[3, 2] is inf"));
  a = valid();
  a.actions = Matrix::Zero(1000, 0);
  CHECK(contains(error_of([&] { construct(a); }), "actions has 0 columns"));
}

TEST_CASE("normalized score: D4RL's formula and reference scores") {
  CHECK(normalized_score(3234.3, "hopper") == doctest::Approx(100.0));
  CHECK(normalized_score(-20.272305, "hopper") == doctest::Approx(0.0).epsilon(1e-12));
  CHECK(normalized_score(12135.0, "halfcheetah") == doctest::Approx(100.0));
  CHECK(normalized_score(-280.178953, "halfcheetah-medium-v2") == doctest::Approx(0.0).epsilon(1e-12));
  CHECK(normalized_score(4592.3, "walker2d-medium-replay-v2") == doctest::Approx(100.0));
  // Halfway between random and expert is 50; hand value: 100 * (1607.0138475 + 20.272305) / 3254.572305.
  CHECK(normalized_score((3234.3 - 20.272305) / 2, "hopper") == doctest::Approx(50.0));
  CHECK(normalized_score(1000.0, "walker2d") == doctest::Approx(100.0 * (1000.0 - 1.629008) / (4592.3 - 1.629008)));
  // gcrl's ports carry their own measured references.
  CHECK(normalized_score(150.0, ReferenceScores{.random = 50.0, .expert = 250.0}) == doctest::Approx(50.0));
  CHECK(contains(error_of([] { (void)normalized_score(1.0, "ant"); }), "no D4RL reference scores for \"ant\""));
  CHECK(contains(error_of([] { (void)normalized_score(1.0, ReferenceScores{.random = 5, .expert = 5}); }),
                 "finite and distinct"));
}

#if GCRL_TEST_HDF5

namespace {

std::filesystem::path temp_file(const std::string& name) { return testing::temp_file("gcrl_test_data", name); }

std::filesystem::path fixture(const std::string& name) { return std::filesystem::path(GCRL_FIXTURE_DIR) / name; }

using testing::read_bytes;
using testing::write_bytes;

using hdf5::Handle;

// Edits a file in place with HDF5's C API, to make the malformed files a reader must refuse.
struct FileEditor {
  hdf5::ErrorPrintingOff quiet;
  Handle file;
  explicit FileEditor(const std::filesystem::path& path)
      : file(H5Fopen(path.c_str(), H5F_ACC_RDWR, H5P_DEFAULT), H5Fclose, "open for editing") {}
  void remove(const std::string& key) { hdf5::check(H5Ldelete(file.get(), key.c_str(), H5P_DEFAULT), "delete " + key); }
  // Replaces `key` by a dataset of `type` and shape `dims`, holding `data` (zeros when null).
  void replace(const std::string& key, hid_t type, std::vector<hsize_t> dims, const void* data = nullptr) {
    if (H5Lexists(file.get(), key.c_str(), H5P_DEFAULT) > 0) remove(key);
    const Handle space(H5Screate_simple(static_cast<int>(dims.size()), dims.data(), nullptr), H5Sclose, "space");
    const Handle dataset(H5Dcreate2(file.get(), key.c_str(), type, space.get(), H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                         H5Dclose, "create " + key);
    hsize_t elements = 1;
    for (const hsize_t d : dims) elements *= d;
    std::vector<unsigned char> zeros(elements * H5Tget_size(type), 0);
    hdf5::check(H5Dwrite(dataset.get(), type, H5S_ALL, H5S_ALL, H5P_DEFAULT, data != nullptr ? data : zeros.data()),
                "write " + key);
  }
};

// The dataset type of a key in a file, for checking what the writer stores.
Handle key_type(const std::filesystem::path& path, const std::string& key) {
  const hdf5::ErrorPrintingOff quiet;
  const Handle file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, "open");
  const Handle dataset(H5Dopen2(file.get(), key.c_str(), H5P_DEFAULT), H5Dclose, "open " + key);
  return Handle(H5Dget_type(dataset.get()), H5Tclose, "type of " + key);
}

bool gzip_compressed(const std::filesystem::path& path, const std::string& key) {
  const hdf5::ErrorPrintingOff quiet;
  const Handle file(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, "open");
  const Handle dataset(H5Dopen2(file.get(), key.c_str(), H5P_DEFAULT), H5Dclose, "open " + key);
  const Handle dcpl(H5Dget_create_plist(dataset.get()), H5Pclose, "dcpl");
  return H5Pget_layout(dcpl.get()) == H5D_CHUNKED && H5Pall_filters_avail(dcpl.get()) > 0 &&
         H5Pget_filter_by_id2(dcpl.get(), H5Z_FILTER_DEFLATE, nullptr, nullptr, nullptr, 0, nullptr, nullptr) >= 0;
}

// An enum exactly like h5py's numpy bool: over a 1-byte signed integer, FALSE = 0, TRUE = 1.
bool is_h5py_bool(hid_t type) {
  if (H5Tget_class(type) != H5T_ENUM || H5Tget_nmembers(type) != 2) return false;
  const Handle base(H5Tget_super(type), H5Tclose, "base");
  if (H5Tequal(base.get(), H5T_STD_I8LE) <= 0) return false;
  std::int8_t value = -1;
  if (H5Tenum_valueof(type, "FALSE", &value) < 0 || value != 0) return false;
  if (H5Tenum_valueof(type, "TRUE", &value) < 0 || value != 1) return false;
  return true;
}

template <class S>
void check_equal(const OfflineDataset<S>& a, const OfflineDataset<S>& b) {
  CHECK(a.observations() == b.observations());
  CHECK(a.actions() == b.actions());
  CHECK(a.rewards() == b.rewards());
  CHECK((a.terminals() == b.terminals()).all());
  CHECK((a.timeouts() == b.timeouts()).all());
  REQUIRE(a.has_next_observations() == b.has_next_observations());
  if (a.has_next_observations()) CHECK(a.next_observations() == b.next_observations());
  REQUIRE(a.has_qpos() == b.has_qpos());
  if (a.has_qpos()) CHECK(a.qpos() == b.qpos());
  REQUIRE(a.has_qvel() == b.has_qvel());
  if (a.has_qvel()) CHECK(a.qvel() == b.qvel());
}

}  // namespace

TEST_CASE("d4rl hdf5: write then read gives the same dataset, float32 and float64") {
  const auto dataset = small_dataset();
  const auto path = temp_file("roundtrip32.hdf5");
  write_d4rl_hdf5(path, dataset, {{"algorithm", "SAC"}, {"iteration", 1000}, {"policy/nonlinearity", "relu"},
                                  {"temperature", 0.5}});
  CHECK_FALSE(std::filesystem::exists(path.string() + ".tmp"));
  check_equal(read_d4rl_hdf5(path), dataset);
  const auto metadata = read_d4rl_metadata(path);
  CHECK(metadata.size() == 4);
  CHECK(std::get<std::string>(metadata.at("algorithm")) == "SAC");
  CHECK(std::get<std::int64_t>(metadata.at("iteration")) == 1000);
  CHECK(std::get<std::string>(metadata.at("policy/nonlinearity")) == "relu");
  CHECK(std::get<double>(metadata.at("temperature")) == 0.5);

  // The layout D4RL's files have: float32 arrays, h5py's bool, gzip chunks, infos/.
  CHECK(H5Tequal(key_type(path, "observations").get(), H5T_IEEE_F32LE) > 0);
  CHECK(H5Tequal(key_type(path, "rewards").get(), H5T_IEEE_F32LE) > 0);
  CHECK(H5Tequal(key_type(path, "infos/qpos").get(), H5T_IEEE_F32LE) > 0);
  CHECK(is_h5py_bool(key_type(path, "terminals").get()));
  CHECK(is_h5py_bool(key_type(path, "timeouts").get()));
  for (const char* key : {"observations", "actions", "next_observations", "rewards", "terminals", "timeouts",
                          "infos/qpos", "infos/qvel"})
    CHECK_MESSAGE(gzip_compressed(path, key), key);

  // A double dataset, stored as float64 on request (and as float32 by default).
  OfflineDatasetBuilder<double> builder({.obs_dim = 2, .act_dim = 1});
  builder.add_transition(Eigen::Vector2d(0.1, 1e-300), Eigen::Matrix<double, 1, 1>(1.0 / 3.0), 0.7, Eigen::Vector2d(0.2, 0.3),
                         false, true);
  builder.add_transition(Eigen::Vector2d(-2.5, 1e200), Eigen::Matrix<double, 1, 1>(0.0), -1.1, Eigen::Vector2d(0, 0), true,
                         false);
  const auto precise = builder.build();
  const auto path64 = temp_file("roundtrip64.hdf5");
  write_d4rl_hdf5(path64, precise, {}, {.precision = FloatPrecision::Float64});
  CHECK(H5Tequal(key_type(path64, "observations").get(), H5T_IEEE_F64LE) > 0);
  check_equal(read_d4rl_hdf5<double>(path64), precise);
  CHECK(read_d4rl_metadata(path64).empty());
  // float64 in the file, float in memory: 1e200 does not fit.
  CHECK(contains(error_of([&] { (void)read_d4rl_hdf5<float>(path64); }), "observations holds"));
  CHECK(contains(error_of([&] { write_d4rl_hdf5(path64, precise); }), "does not fit in float32"));
  CHECK(read_d4rl_hdf5<double>(path64).observations()(1, 1) == 1e200);  // the failed write left the file

  // Optional keys absent, and an empty dataset.
  const auto bare = small_dataset(false);
  write_d4rl_hdf5(path, bare);
  CHECK_FALSE(read_d4rl_hdf5(path).has_next_observations());
  const auto empty = OfflineDatasetBuilder<float>({.obs_dim = 11, .act_dim = 3}).build();
  write_d4rl_hdf5(path, empty);
  const auto read_empty = read_d4rl_hdf5(path);
  CHECK(read_empty.size() == 0);
  CHECK(read_empty.obs_dim() == 11);

  CHECK(contains(error_of([&] { write_d4rl_hdf5(path, bare, {{"bad//key", "x"}}); }), "invalid metadata key"));
  CHECK(contains(error_of([&] { write_d4rl_hdf5(temp_file("no/such/dir.hdf5"), bare); }), "cannot create"));
}

TEST_CASE("d4rl hdf5: the fixture h5py wrote in D4RL's layout loads with exact values") {
  const auto path = fixture("d4rl_hopper_tiny.hdf5");
  const auto dataset = read_d4rl_hdf5(path);
  REQUIRE(dataset.size() == 60);
  REQUIRE(dataset.obs_dim() == 11);
  REQUIRE(dataset.act_dim() == 3);
  REQUIRE(dataset.has_next_observations());
  REQUIRE(dataset.qpos().cols() == 6);
  REQUIRE(dataset.qvel().cols() == 6);
  int mismatches = 0;
  for (int i = 0; i < 60; ++i) {
    for (int j = 0; j < 11; ++j) {
      mismatches += dataset.observations()(i, j) != float((i * 11 + j) * 0.125 - 40.0);
      mismatches += dataset.next_observations()(i, j) != float((i * 11 + j) * 0.125 - 39.5);
    }
    for (int j = 0; j < 3; ++j) mismatches += dataset.actions()(i, j) != float((((i * 3 + j) % 17) - 8.0) / 16.0);
    for (int j = 0; j < 6; ++j) {
      mismatches += dataset.qpos()(i, j) != float((i * 6 + j) * 0.5);
      mismatches += dataset.qvel()(i, j) != float((i * 6 + j) * -0.25);
    }
    mismatches += dataset.rewards()[i] != float(1.0 + 0.25 * i);
    mismatches += dataset.terminals()[i] != (i == 19);
    mismatches += dataset.timeouts()[i] != (i == 44);
  }
  CHECK(mismatches == 0);
  const auto episodes = dataset.episodes();
  REQUIRE(episodes.size() == 3);
  CHECK((episodes[0].begin == 0 && episodes[0].end == 20 && episodes[0].ended_by == EpisodeEnd::Terminal));
  CHECK((episodes[1].begin == 20 && episodes[1].end == 45 && episodes[1].ended_by == EpisodeEnd::Timeout));
  CHECK((episodes[2].begin == 45 && episodes[2].end == 60 && !episodes[2].complete()));
  CHECK(episodes[0].episode_return == 67.5);  // 20 + 0.25 * (0 + ... + 19)
  CHECK(episodes[1].episode_return == 225.0);
  CHECK(episodes[2].episode_return == 210.0);

  // Scalar metadata, variable- and fixed-length strings; the policy weight array is not metadata.
  const auto metadata = read_d4rl_metadata(path);
  CHECK(metadata.size() == 4);
  CHECK(std::get<std::string>(metadata.at("algorithm")) == "SAC");
  CHECK(std::get<std::int64_t>(metadata.at("iteration")) == 1000);
  CHECK(std::get<std::string>(metadata.at("policy/nonlinearity")) == "relu");
  CHECK(std::get<std::string>(metadata.at("policy/output_distribution")) == "tanh_gaussian");

  // gcrl writes the same layout back: a second read is equal.
  const auto copy = temp_file("fixture_copy.hdf5");
  write_d4rl_hdf5(copy, dataset, {{"algorithm", "SAC"}});
  check_equal(read_d4rl_hdf5(copy), dataset);
}

TEST_CASE("d4rl hdf5: the medium-replay-style fixture (float64, rewards (N, 1), no next_observations)") {
  const auto path = fixture("d4rl_hopper_medium_replay_tiny.hdf5");
  const auto precise = read_d4rl_hdf5<double>(path);
  const auto single = read_d4rl_hdf5<float>(path);
  REQUIRE(precise.size() == 40);
  CHECK_FALSE(precise.has_next_observations());
  CHECK(precise.observations()(39, 10) == (39 * 11 + 10) * 0.125 - 40.0);
  CHECK(precise.actions()(7, 2) == (((7 * 3 + 2) % 17) - 8.0) / 16.0);
  CHECK(precise.rewards()[39] == 1.0 + 0.25 * 39);
  CHECK(precise.qvel()(3, 1) == (3 * 6 + 1) * -0.25);
  CHECK(single.observations() == precise.observations().cast<float>());
  const auto episodes = precise.episodes();
  REQUIRE(episodes.size() == 3);
  CHECK((episodes[0].end == 10 && episodes[0].ended_by == EpisodeEnd::Terminal));
  CHECK((episodes[1].end == 30 && episodes[1].ended_by == EpisodeEnd::Timeout));
  CHECK((episodes[2].end == 40 && !episodes[2].complete()));
  CHECK(episodes[0].episode_return == 10 + 0.25 * 45);
  CHECK(std::get<std::int64_t>(read_d4rl_metadata(path).at("iteration")) == 250);
}

TEST_CASE("d4rl hdf5: malformed files are refused with the key named") {
  const auto base = temp_file("malformed_base.hdf5");
  write_d4rl_hdf5(base, small_dataset());
  const auto path = temp_file("malformed.hdf5");
  const auto edited = [&](auto&& edit) {
    std::filesystem::copy_file(base, path, std::filesystem::copy_options::overwrite_existing);
    {
      FileEditor editor(path);
      edit(editor);
    }
    return error_of([&] { (void)read_d4rl_hdf5(path); });
  };
  const auto accepted = [&](auto&& edit) {
    edited(edit);
    return read_d4rl_hdf5(path);
  };

  for (const char* key : {"observations", "actions", "rewards", "terminals", "timeouts"}) {
    const auto message = edited([&](FileEditor& e) { e.remove(key); });
    CHECK_MESSAGE(contains(message, "missing key " + std::string(key)), message);
  }
  CHECK(contains(edited([](FileEditor& e) { e.replace("observations", H5T_NATIVE_FLOAT, {9 * 3}); }),
                 "observations has rank 1 (shape (27,)), expected 2"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("rewards", H5T_NATIVE_FLOAT, {9, 2}); }),
                 "rewards has shape (9, 2), expected (N,) or (N, 1)"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("terminals", H5T_NATIVE_INT8, {9, 1, 1}); }),
                 "terminals has shape (9, 1, 1)"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("actions", H5T_NATIVE_FLOAT, {8, 2}); }),
                 "actions has 8 rows, observations 9"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("timeouts", H5T_NATIVE_UINT8, {10}); }),
                 "timeouts has 10 rows, observations 9"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("next_observations", H5T_NATIVE_FLOAT, {9, 4}); }),
                 "next_observations has 4 columns, observations 3"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("infos/qpos", H5T_NATIVE_FLOAT, {7, 2}); }),
                 "infos/qpos has 7 rows, observations 9"));

  // dtypes: strings, integers and float16 are not observations; floats are not flags.
  CHECK(contains(edited([](FileEditor& e) {
                   const Handle text(H5Tcopy(H5T_C_S1), H5Tclose, "string type");
                   H5Tset_size(text.get(), 8);
                   e.replace("observations", text.get(), {9, 3});
                 }),
                 "observations has dtype string, expected float32 or float64"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("actions", H5T_NATIVE_INT64, {9, 2}); }),
                 "actions has dtype int64, expected float32 or float64"));
  CHECK(contains(edited([](FileEditor& e) {
                   const Handle half(H5Tcopy(H5T_IEEE_F32LE), H5Tclose, "half");
                   H5Tset_fields(half.get(), 15, 10, 5, 0, 10);
                   H5Tset_size(half.get(), 2);
                   e.replace("rewards", half.get(), {9});
                 }),
                 "rewards has dtype float16, expected float32 or float64"));
  CHECK(contains(edited([](FileEditor& e) { e.replace("terminals", H5T_NATIVE_FLOAT, {9}); }),
                 "terminals has dtype float32, expected bool or an integer type"));
  CHECK(contains(edited([](FileEditor& e) {
                   const Handle other(H5Tenum_create(H5T_NATIVE_INT8), H5Tclose, "enum");
                   const std::int8_t no = 0, yes = 2;
                   H5Tenum_insert(other.get(), "NO", &no);
                   H5Tenum_insert(other.get(), "YES", &yes);
                   e.replace("terminals", other.get(), {9});
                 }),
                 "terminals is an enum other than h5py's bool"));

  // Values: flags other than 0/1, non-finite floats.
  const std::vector<std::int32_t> two = {0, 0, 2, 0, 0, 0, 0, 0, 0};
  CHECK(contains(edited([&](FileEditor& e) { e.replace("timeouts", H5T_NATIVE_INT32, {9}, two.data()); }),
                 "timeouts[2] is 2, expected 0 or 1"));
  std::vector<double> rewards(9, 1.0);
  rewards[4] = std::numeric_limits<double>::quiet_NaN();
  CHECK(contains(edited([&](FileEditor& e) { e.replace("rewards", H5T_NATIVE_DOUBLE, {9, 1}, rewards.data()); }),
                 "rewards[4] is nan"));
  std::vector<float> qvel(9, 0.0f);
  qvel[8] = INFINITY;
  CHECK(contains(edited([&](FileEditor& e) { e.replace("infos/qvel", H5T_NATIVE_FLOAT, {9, 1}, qvel.data()); }),
                 "infos/qvel[8, 0] is inf"));

  // Integer flags (uint8, int64) as older files and other tools store them are accepted,
  // (N, 1) rewards too; infos/ and next_observations are optional.
  const std::vector<std::uint8_t> ones_at_3 = {0, 0, 0, 1, 0, 0, 0, 0, 1};
  const auto flags_as_uint8 = accepted([&](FileEditor& e) { e.replace("terminals", H5T_NATIVE_UINT8, {9}, ones_at_3.data()); });
  CHECK(flags_as_uint8.terminals()[3]);
  CHECK(flags_as_uint8.terminals()[8]);
  CHECK(flags_as_uint8.episodes().size() == 3);
  const std::vector<std::int64_t> timeout_at_6 = {0, 0, 0, 0, 0, 0, 1, 0, 0};
  CHECK(accepted([&](FileEditor& e) { e.replace("timeouts", H5T_STD_I64BE, {9}, nullptr); }).episodes().size() == 2);
  CHECK(accepted([&](FileEditor& e) { e.replace("timeouts", H5T_NATIVE_INT64, {9}, timeout_at_6.data()); })
            .timeouts()[6]);
  const auto without_infos = accepted([](FileEditor& e) {
    e.remove("infos");
    e.remove("next_observations");
  });
  CHECK_FALSE(without_infos.has_qpos());
  CHECK_FALSE(without_infos.has_next_observations());

  CHECK(contains(error_of([] { (void)read_d4rl_hdf5(temp_file("does_not_exist.hdf5")); }), "no such file"));
}

TEST_CASE("d4rl hdf5: truncated, corrupt and random files are refused, never a crash") {
  const auto source = fixture("d4rl_hopper_tiny.hdf5");
  const std::string bytes = read_bytes(source);
  REQUIRE(bytes.size() > 10000);
  const auto path = temp_file("damaged.hdf5");
  const std::size_t size = bytes.size();
  for (const std::size_t cut : {std::size_t{0}, std::size_t{1}, std::size_t{8}, std::size_t{96}, std::size_t{800},
                                std::size_t{4096}, size / 3, size / 2, size - 2000, size - 1}) {
    write_bytes(path, bytes.substr(0, cut));
    const auto message = error_of([&] { (void)read_d4rl_hdf5(path); });
    CHECK_MESSAGE(contains(message, "not a readable HDF5 file"), "cut at ", cut, ": ", message);
    CHECK(!error_of([&] { (void)read_d4rl_metadata(path); }).empty());
  }

  std::mt19937 rng(7);
  std::string noise(8192, '\0');
  for (char& c : noise) c = static_cast<char>(rng() & 0xff);
  write_bytes(path, noise);
  CHECK(contains(error_of([&] { (void)read_d4rl_hdf5(path); }), "not a readable HDF5 file"));
  // HDF5's signature, then noise.
  write_bytes(path, std::string("\x89HDF\r\n\x1a\n", 8) + noise);
  CHECK(contains(error_of([&] { (void)read_d4rl_hdf5(path); }), "not a readable HDF5 file"));

  // Damaged bytes, one at a time, where HDF5 1.10 validates what it reads: the superblock (the
  // first 96 bytes) and the gzip-compressed chunks of every array (zlib's checksum). Each file
  // loads (the byte was unused, or a value changed into another valid one) or is refused with
  // gcrl::Error. Object headers are not swept: HDF5 before 2.0 does not check every field it
  // decodes there (a chunk layout's element size, an enum's members, a global heap entry) and
  // can crash inside the library itself, or leak a half-opened file on the error path.
  std::vector<std::size_t> offsets;
  for (std::size_t offset = 0; offset < 96; ++offset) offsets.push_back(offset);
  {
    const hdf5::ErrorPrintingOff quiet;
    const Handle file(H5Fopen(source.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose, "open");
    for (const char* key : {"observations", "next_observations", "actions", "rewards", "terminals", "timeouts",
                            "infos/qpos", "infos/qvel"}) {
      const Handle dataset(H5Dopen2(file.get(), key, H5P_DEFAULT), H5Dclose, key);
      const Handle space(H5Dget_space(dataset.get()), H5Sclose, key);
      hsize_t chunks = 0;
      REQUIRE(H5Dget_num_chunks(dataset.get(), space.get(), &chunks) >= 0);
      for (hsize_t c = 0; c < chunks; ++c) {
        haddr_t address = 0;
        hsize_t bytes_in_chunk = 0;
        REQUIRE(H5Dget_chunk_info(dataset.get(), space.get(), c, nullptr, nullptr, &address, &bytes_in_chunk) >= 0);
        for (hsize_t b = 0; b < bytes_in_chunk; b += 7) offsets.push_back(static_cast<std::size_t>(address + b));
        offsets.push_back(static_cast<std::size_t>(address + bytes_in_chunk - 1));
      }
    }
  }
  int refused = 0, loaded = 0;
  for (const std::size_t offset : offsets) {
    std::string damaged = bytes;
    damaged[offset] = static_cast<char>(damaged[offset] ^ 0x5a);
    write_bytes(path, damaged);
    try {
      (void)read_d4rl_hdf5(path);
      (void)read_d4rl_metadata(path);
      ++loaded;
    } catch (const gcrl::Error&) {
      ++refused;
    }
  }
  MESSAGE(offsets.size(), " files with one damaged byte: ", refused, " refused, ", loaded, " loaded");
  CHECK(refused > 0);
}

#endif  // GCRL_TEST_HDF5
