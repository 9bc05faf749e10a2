// What SAC's training loop (algo/sac.hpp) needs of a learner for an environment Env: the same
// observation and action sizes, batches of TransitionBatch rows in its scalar type (what the
// replay buffer samples), a sampled action and the deterministic one for one observation
// (both in the squashed space [−1, 1]^A), one update on a batch (returning SacUpdateStats),
// the learning settings of a SacAgentConfig (configure), and a checkpoint in two phases
// (write; stage, which checks everything without changing the agent, then commit).
// nn::SacAgent (nn/sac_agent.hpp) is one; gcrl/sac.hpp names it for an environment.
#pragma once

#include <concepts>

#include "gcrl/core/random.hpp"
#include "gcrl/core/sac_agent_types.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/transition_batch.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::algo::sac {

using UpdateStats = SacUpdateStats;

template <class A, class Env>
concept AgentFor =
    env::Environment<Env> && env::ContinuousActions<Env> &&
    requires(A agent, const typename Env::Observation& observation, Rng& rng, const typename A::Batch& batch,
             const SacAgentConfig& config, SafetensorsWriter& writer, SafetensorsFile& file) {
      typename A::Scalar;
      requires A::obs_dim == Env::obs_dim;
      requires A::action_dim == Env::action_dim;
      requires std::same_as<typename A::Batch, TransitionBatch<typename A::Scalar, Env::obs_dim, Env::action_dim>>;
      { agent.act(observation, rng) } -> std::convertible_to<typename Env::Action>;
      { agent.deterministic_action(observation) } -> std::convertible_to<typename Env::Action>;
      { agent.update(batch, rng) } -> std::same_as<UpdateStats>;
      agent.configure(config);
      agent.write(writer);
      agent.commit(agent.stage(file));
    };

}  // namespace gcrl::algo::sac
