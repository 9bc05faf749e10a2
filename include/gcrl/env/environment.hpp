// The plain Environment concept, with Gymnasium's step semantics: `terminated` means
// the task reached a terminal state (the value of what follows is zero), `truncated`
// means a time limit or similar cut the episode short.
#pragma once

#include <concepts>

#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"

namespace gcrl::env {

template <class Observation>
struct StepResult {
  Observation observation;
  double reward = 0.0;
  bool terminated = false;
  bool truncated = false;
};

// A discrete action space: actions are integers in [0, num_actions).
template <class E>
concept DiscreteActions = requires {
  { E::num_actions } -> std::convertible_to<int>;
  requires std::same_as<typename E::Action, int>;
};

// A continuous box action space: `action_dim` reals, each within [action_low, action_high].
template <class E>
concept ContinuousActions = requires {
  { E::action_dim } -> std::convertible_to<int>;
  { E::action_low } -> std::convertible_to<double>;
  { E::action_high } -> std::convertible_to<double>;
  requires std::same_as<typename E::Action, Vec<double, E::action_dim>>;
};

template <class E>
concept Environment = requires(E env, Rng& rng, const typename E::Action& action) {
  { E::obs_dim } -> std::convertible_to<int>;
  requires std::same_as<typename E::Observation, Vec<double, E::obs_dim>>;
  requires DiscreteActions<E> || ContinuousActions<E>;
  { env.reset(rng) } -> std::same_as<typename E::Observation>;
  { env.step(action) } -> std::same_as<StepResult<typename E::Observation>>;
};

// The action space of Env as static members (num_actions, or action_dim, action_low and
// action_high), for wrappers to inherit so that they are Environments of the same kind.
template <class Env, bool Discrete = DiscreteActions<Env>>
struct ActionSpaceOf {
  static constexpr int num_actions = Env::num_actions;
};
template <class Env>
struct ActionSpaceOf<Env, false> {
  static constexpr int action_dim = Env::action_dim;
  static constexpr double action_low = Env::action_low;
  static constexpr double action_high = Env::action_high;
};

}  // namespace gcrl::env
