// What PPO needs of a policy, for an environment Env: the same observation size and action
// type, a parameter arena (optimizer, clipping, checkpoints), acting on one observation
// (a sampled action with its log-probability and the value estimate), a value estimate alone
// (to bootstrap after the rollout), and a batched evaluate/backward pair: evaluate writes the
// log-probabilities of given actions, the entropies and the values of a batch; backward takes
// the loss's derivatives w.r.t. those three and accumulates the parameter gradients.
// nn::CategoricalActorCritic and nn::GaussianActorCritic are two such policies.
#pragma once

#include <concepts>
#include <span>
#include <vector>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::algo {

template <class P, class Env>
concept PpoPolicyFor =
    env::Environment<Env> &&
    requires(P policy, const P& const_policy, const typename Env::Observation& observation, Rng& rng,
             const Rows<typename P::Scalar, Env::obs_dim>& observations,
             std::span<const typename Env::Action> actions, std::vector<double>& out,
             std::span<const double> derivative) {
      typename P::Scalar;
      requires P::obs_dim == Env::obs_dim;
      requires std::same_as<typename P::Action, typename Env::Action>;
      { policy.parameters() } -> std::same_as<ParameterArena<typename P::Scalar>&>;
      { const_policy.parameters() } -> std::same_as<const ParameterArena<typename P::Scalar>&>;
      { policy.act(observation, rng).action } -> std::convertible_to<typename Env::Action>;
      { policy.act(observation, rng).log_prob } -> std::convertible_to<double>;
      { policy.act(observation, rng).value } -> std::convertible_to<double>;
      { policy.value(observation) } -> std::convertible_to<double>;
      policy.evaluate(observations, actions, out, out, out);
      policy.backward(derivative, derivative, derivative);
    };

}  // namespace gcrl::algo
