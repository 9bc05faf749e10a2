// An offline RL dataset in D4RL's flat layout: one row per transition, N rows.
//
//   observations (N, obs_dim)   actions (N, act_dim)   rewards (N)
//   next_observations (N, obs_dim), optional           terminals (N), timeouts (N)
//   qpos (N, nq), qvel (N, nv), optional (D4RL's infos/qpos, infos/qvel)
//
// Widths are a property of the data (of a file), so the matrices are runtime-width; a
// caller whose environment knows its widths at compile time gets typed views
// (`observations_as<Env::obs_dim>()`) that check them once.
//
// Episodes are implicit, as in D4RL (decision_transformer_d4rl_mujoco.md §2.3): an episode
// ends at row i iff terminals[i] or timeouts[i]; the rows after the last end are an
// incomplete episode (D4RL files are cut to exactly N rows, so the last one usually is).
//
// Every dataset is validated when it is made (consistent lengths, finite values); a
// mistake throws gcrl::Error naming the field. No HDF5 here: d4rl_hdf5.hpp reads and
// writes files.
#pragma once

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "gcrl/core/error.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::data {

template <class S>
using DynamicRows = Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
template <class S>
using DynamicVector = Eigen::Matrix<S, Eigen::Dynamic, 1>;
using Flags = Eigen::Array<bool, Eigen::Dynamic, 1>;

// The arrays of a dataset, as plain data; OfflineDataset validates them.
template <class S = float>
struct DatasetArrays {
  DynamicRows<S> observations;
  DynamicRows<S> actions;
  DynamicVector<S> rewards;
  std::optional<DynamicRows<S>> next_observations;
  Flags terminals;
  Flags timeouts;
  std::optional<DynamicRows<S>> qpos;
  std::optional<DynamicRows<S>> qvel;
};

// How an episode ended. Both flags may be set on one row (a terminal on the last step).
enum class EpisodeEnd { Terminal, Timeout, Incomplete };

struct Episode {
  Eigen::Index begin = 0;  // first row
  Eigen::Index end = 0;    // one past the last row
  EpisodeEnd ended_by = EpisodeEnd::Incomplete;
  double episode_return = 0;  // undiscounted sum of rewards[begin, end), accumulated in double

  Eigen::Index length() const { return end - begin; }
  bool complete() const { return ended_by != EpisodeEnd::Incomplete; }
};

namespace detail {

template <class Matrix>
void check_finite(const Matrix& values, const std::string& where, const char* field) {
  for (Eigen::Index r = 0; r < values.rows(); ++r)
    for (Eigen::Index c = 0; c < values.cols(); ++c) {
      const auto v = values(r, c);
      if (std::isfinite(v)) continue;
      const std::string index = values.cols() == 1 && Matrix::ColsAtCompileTime == 1
                                    ? std::to_string(r)
                                    : std::to_string(r) + ", " + std::to_string(c);
      throw Error(where + field + "[" + index + "] is " + (std::isnan(v) ? "nan" : "inf") +
                  ", expected a finite value");
    }
}

inline void check_rows(Eigen::Index rows, Eigen::Index n, const std::string& where, const char* field) {
  if (rows != n)
    throw Error(where + field + " has " + std::to_string(rows) + " rows, observations " + std::to_string(n));
}

// `where` prefixes every message (a file name and ": ", or empty).
template <class S>
void validate(const DatasetArrays<S>& a, const std::string& where) {
  const Eigen::Index n = a.observations.rows();
  if (a.observations.cols() < 1) throw Error(where + "observations has 0 columns, expected obs_dim >= 1");
  if (a.actions.cols() < 1) throw Error(where + "actions has 0 columns, expected act_dim >= 1");
  check_rows(a.actions.rows(), n, where, "actions");
  check_rows(a.rewards.rows(), n, where, "rewards");
  check_rows(a.terminals.rows(), n, where, "terminals");
  check_rows(a.timeouts.rows(), n, where, "timeouts");
  if (a.next_observations) {
    check_rows(a.next_observations->rows(), n, where, "next_observations");
    if (a.next_observations->cols() != a.observations.cols())
      throw Error(where + "next_observations has " + std::to_string(a.next_observations->cols()) +
                  " columns, observations " + std::to_string(a.observations.cols()));
  }
  if (a.qpos) check_rows(a.qpos->rows(), n, where, "qpos");
  if (a.qvel) check_rows(a.qvel->rows(), n, where, "qvel");
  check_finite(a.observations, where, "observations");
  check_finite(a.actions, where, "actions");
  check_finite(a.rewards, where, "rewards");
  if (a.next_observations) check_finite(*a.next_observations, where, "next_observations");
  if (a.qpos) check_finite(*a.qpos, where, "qpos");
  if (a.qvel) check_finite(*a.qvel, where, "qvel");
}

}  // namespace detail

template <class S = float>
class OfflineDataset {
 public:
  using Scalar = S;
  using Matrix = DynamicRows<S>;
  using Vector = DynamicVector<S>;

  // Validates: throws gcrl::Error naming the field. `where` prefixes messages (a file name).
  explicit OfflineDataset(DatasetArrays<S> arrays, const std::string& where = "")
      : arrays_(std::move(arrays)) {
    detail::validate(arrays_, where);
  }

  Eigen::Index size() const { return arrays_.observations.rows(); }
  Eigen::Index obs_dim() const { return arrays_.observations.cols(); }
  Eigen::Index act_dim() const { return arrays_.actions.cols(); }

  const Matrix& observations() const { return arrays_.observations; }
  const Matrix& actions() const { return arrays_.actions; }
  const Vector& rewards() const { return arrays_.rewards; }
  const Flags& terminals() const { return arrays_.terminals; }
  const Flags& timeouts() const { return arrays_.timeouts; }
  bool has_next_observations() const { return arrays_.next_observations.has_value(); }
  bool has_qpos() const { return arrays_.qpos.has_value(); }
  bool has_qvel() const { return arrays_.qvel.has_value(); }
  // Absent optional fields are a gcrl::Error, not undefined behaviour.
  const Matrix& next_observations() const { return optional_field(arrays_.next_observations, "next_observations"); }
  const Matrix& qpos() const { return optional_field(arrays_.qpos, "qpos"); }
  const Matrix& qvel() const { return optional_field(arrays_.qvel, "qvel"); }

  const DatasetArrays<S>& arrays() const { return arrays_; }
  DatasetArrays<S> release() && { return std::move(arrays_); }

  // Compile-time-width views, for environments that know obs_dim / action_dim.
  template <int ObsDim>
  Eigen::Map<const Rows<S, ObsDim>> observations_as() const {
    check_width(obs_dim(), ObsDim, "observations");
    return {arrays_.observations.data(), size(), ObsDim};
  }
  template <int ObsDim>
  Eigen::Map<const Rows<S, ObsDim>> next_observations_as() const {
    check_width(obs_dim(), ObsDim, "next_observations");
    return {next_observations().data(), size(), ObsDim};
  }
  template <int ActDim>
  Eigen::Map<const Rows<S, ActDim>> actions_as() const {
    check_width(act_dim(), ActDim, "actions");
    return {arrays_.actions.data(), size(), ActDim};
  }

  // Episodes in row order, D4RL's rule; the trailing rows with no end flag, if any, are the
  // last entry with ended_by == Incomplete.
  std::vector<Episode> episodes() const {
    std::vector<Episode> result;
    Episode current;
    for (Eigen::Index i = 0; i < size(); ++i) {
      current.episode_return += static_cast<double>(arrays_.rewards[i]);
      if (!arrays_.terminals[i] && !arrays_.timeouts[i]) continue;
      current.end = i + 1;
      current.ended_by = arrays_.terminals[i] ? EpisodeEnd::Terminal : EpisodeEnd::Timeout;
      result.push_back(current);
      current = Episode{.begin = i + 1, .end = i + 1};
    }
    if (current.begin < size()) {
      current.end = size();
      result.push_back(current);
    }
    return result;
  }

 private:
  static const Matrix& optional_field(const std::optional<Matrix>& field, const char* name) {
    if (!field) throw Error(std::string("this dataset has no ") + name);
    return *field;
  }
  static void check_width(Eigen::Index found, int expected, const char* field) {
    if (found != expected)
      throw Error(std::string(field) + " has " + std::to_string(found) + " columns, expected " +
                  std::to_string(expected));
  }

  DatasetArrays<S> arrays_;
};

// Which fields a builder's transitions carry; a width of 0 means the field is absent.
struct DatasetShape {
  Eigen::Index obs_dim = 0;
  Eigen::Index act_dim = 0;
  bool next_observations = true;
  Eigen::Index qpos_dim = 0;
  Eigen::Index qvel_dim = 0;
};

// Appends transitions or whole episodes, checking each as it comes (widths, finite values,
// no new episode while the previous one has no end flag), then build() makes the dataset.
template <class S = float>
class OfflineDatasetBuilder {
 public:
  using Matrix = DynamicRows<S>;
  using Vector = DynamicVector<S>;

  explicit OfflineDatasetBuilder(DatasetShape shape) : shape_(shape) {
    if (shape.obs_dim < 1) throw Error("OfflineDatasetBuilder: obs_dim must be >= 1");
    if (shape.act_dim < 1) throw Error("OfflineDatasetBuilder: act_dim must be >= 1");
    if (shape.qpos_dim < 0 || shape.qvel_dim < 0) throw Error("OfflineDatasetBuilder: negative qpos/qvel width");
  }

  Eigen::Index size() const { return static_cast<Eigen::Index>(rewards_.size()); }
  // Room for `rows` transitions in all, so a long collection does not reallocate.
  void reserve(Eigen::Index rows) {
    const auto n = static_cast<std::size_t>(rows);
    observations_.reserve(n * static_cast<std::size_t>(shape_.obs_dim));
    actions_.reserve(n * static_cast<std::size_t>(shape_.act_dim));
    if (shape_.next_observations) next_observations_.reserve(n * static_cast<std::size_t>(shape_.obs_dim));
    qpos_.reserve(n * static_cast<std::size_t>(shape_.qpos_dim));
    qvel_.reserve(n * static_cast<std::size_t>(shape_.qvel_dim));
    rewards_.reserve(n);
    terminals_.reserve(n);
    timeouts_.reserve(n);
  }
  // Whether the last row added ended its episode (true for an empty builder).
  bool at_episode_boundary() const { return size() == 0 || terminals_.back() || timeouts_.back(); }

  // One transition. Vectors are any Eigen vector expressions; pass an empty vector
  // (Vector{}) for a field the shape says is absent.
  template <class Obs, class Act, class NextObs, class Qpos = Vector, class Qvel = Vector>
  OfflineDatasetBuilder& add_transition(const Eigen::MatrixBase<Obs>& observation,
                                        const Eigen::MatrixBase<Act>& action, S reward,
                                        const Eigen::MatrixBase<NextObs>& next_observation, bool terminal,
                                        bool timeout, const Eigen::MatrixBase<Qpos>& qpos = Vector{},
                                        const Eigen::MatrixBase<Qvel>& qvel = Vector{}) {
    const Eigen::Index row = size();
    check_vector(observation, shape_.obs_dim, row, "observation");
    check_vector(action, shape_.act_dim, row, "action");
    check_vector(next_observation, shape_.next_observations ? shape_.obs_dim : 0, row, "next_observation");
    check_vector(qpos, shape_.qpos_dim, row, "qpos");
    check_vector(qvel, shape_.qvel_dim, row, "qvel");
    if (!std::isfinite(reward)) throw Error(transition_name(row) + "reward is not finite");
    append(observations_, observation);
    append(actions_, action);
    append(next_observations_, next_observation);
    append(qpos_, qpos);
    append(qvel_, qvel);
    rewards_.push_back(reward);
    terminals_.push_back(terminal ? 1 : 0);
    timeouts_.push_back(timeout ? 1 : 0);
    return *this;
  }

  // A whole episode of T rows; its last row gets the end flag `ended_by` (Incomplete: none).
  // Refused while the previous episode is still open.
  OfflineDatasetBuilder& add_episode(const Eigen::Ref<const Matrix>& observations,
                                     const Eigen::Ref<const Matrix>& actions,
                                     const Eigen::Ref<const Vector>& rewards,
                                     const Eigen::Ref<const Matrix>& next_observations, EpisodeEnd ended_by,
                                     const Eigen::Ref<const Matrix>& qpos = Matrix{},
                                     const Eigen::Ref<const Matrix>& qvel = Matrix{}) {
    const std::string where = "episode starting at row " + std::to_string(size()) + ": ";
    if (!at_episode_boundary())
      throw Error(where + "the previous episode (ending at row " + std::to_string(size() - 1) +
                  ") has no terminal or timeout flag");
    const Eigen::Index t = observations.rows();
    if (t < 1) throw Error(where + "observations has 0 rows");
    check_episode_rows(actions.rows(), t, shape_.act_dim > 0, where, "actions");
    check_episode_rows(rewards.rows(), t, true, where, "rewards");
    check_episode_rows(next_observations.rows(), t, shape_.next_observations, where, "next_observations");
    check_episode_rows(qpos.rows(), t, shape_.qpos_dim > 0, where, "qpos");
    check_episode_rows(qvel.rows(), t, shape_.qvel_dim > 0, where, "qvel");
    const Eigen::Index first = size();
    try {
      for (Eigen::Index i = 0; i < t; ++i) {
        const bool last = i + 1 == t;
        add_transition(observations.row(i), actions.row(i), rewards[i],
                       shape_.next_observations ? Vector(next_observations.row(i).transpose()) : Vector{},
                       last && ended_by == EpisodeEnd::Terminal, last && ended_by == EpisodeEnd::Timeout,
                       shape_.qpos_dim > 0 ? Vector(qpos.row(i).transpose()) : Vector{},
                       shape_.qvel_dim > 0 ? Vector(qvel.row(i).transpose()) : Vector{});
      }
    } catch (...) {
      truncate(first);  // all or nothing
      throw;
    }
    return *this;
  }

  // Makes the dataset; the builder is empty afterwards.
  OfflineDataset<S> build() {
    const Eigen::Index n = size();
    DatasetArrays<S> a;
    a.observations = to_matrix(observations_, n, shape_.obs_dim);
    a.actions = to_matrix(actions_, n, shape_.act_dim);
    a.rewards = Eigen::Map<const Vector>(rewards_.data(), n);
    if (shape_.next_observations) a.next_observations = to_matrix(next_observations_, n, shape_.obs_dim);
    a.terminals.resize(n);
    a.timeouts.resize(n);
    for (Eigen::Index i = 0; i < n; ++i) {
      a.terminals[i] = terminals_[static_cast<std::size_t>(i)] != 0;
      a.timeouts[i] = timeouts_[static_cast<std::size_t>(i)] != 0;
    }
    if (shape_.qpos_dim > 0) a.qpos = to_matrix(qpos_, n, shape_.qpos_dim);
    if (shape_.qvel_dim > 0) a.qvel = to_matrix(qvel_, n, shape_.qvel_dim);
    *this = OfflineDatasetBuilder(shape_);  // frees the rows' memory
    return OfflineDataset<S>(std::move(a));
  }

 private:
  static std::string transition_name(Eigen::Index row) { return "transition " + std::to_string(row) + ": "; }
  // Messages are made only on failure: a million transitions make no strings.
  template <class V>
  static void check_vector(const Eigen::MatrixBase<V>& v, Eigen::Index expected, Eigen::Index row, const char* field) {
    if (v.size() != expected)
      throw Error(transition_name(row) + field + " has " + std::to_string(v.size()) + " values, expected " +
                  std::to_string(expected) +
                  (expected == 0 ? " (the dataset's shape has no " + std::string(field) + ")" : ""));
    for (Eigen::Index i = 0; i < v.size(); ++i)
      if (!std::isfinite(static_cast<S>(v.derived().coeff(i))))
        throw Error(transition_name(row) + field + "[" + std::to_string(i) + "] is not finite");
  }
  static void check_episode_rows(Eigen::Index rows, Eigen::Index t, bool present, const std::string& where,
                                 const char* field) {
    if (present && rows != t)
      throw Error(where + field + " has " + std::to_string(rows) + " rows, observations " + std::to_string(t));
  }
  template <class V>
  static void append(std::vector<S>& to, const Eigen::MatrixBase<V>& v) {
    for (Eigen::Index i = 0; i < v.size(); ++i) to.push_back(static_cast<S>(v.derived().coeff(i)));
  }
  static Matrix to_matrix(const std::vector<S>& values, Eigen::Index rows, Eigen::Index cols) {
    return Eigen::Map<const Matrix>(values.data(), rows, cols);
  }
  void truncate(Eigen::Index rows) {
    const auto n = static_cast<std::size_t>(rows);
    observations_.resize(n * static_cast<std::size_t>(shape_.obs_dim));
    actions_.resize(n * static_cast<std::size_t>(shape_.act_dim));
    next_observations_.resize(shape_.next_observations ? n * static_cast<std::size_t>(shape_.obs_dim) : 0);
    qpos_.resize(n * static_cast<std::size_t>(shape_.qpos_dim));
    qvel_.resize(n * static_cast<std::size_t>(shape_.qvel_dim));
    rewards_.resize(n);
    terminals_.resize(n);
    timeouts_.resize(n);
  }

  DatasetShape shape_;
  std::vector<S> observations_, actions_, next_observations_, qpos_, qvel_, rewards_;
  std::vector<std::uint8_t> terminals_, timeouts_;
};

}  // namespace gcrl::data
