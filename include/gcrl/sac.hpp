// Everything a SAC user needs: the learner nn::SacAgent (networks, losses, update,
// checkpoint), the training loop algo::sac (train, evaluate, Run, its events), the replay
// buffer and the environment concepts, and the alias that names the learner for an
// environment, which algo/ cannot hold (it reaches the learner only through sac::AgentFor):
//
//   gcrl::algo::sac::SacConfig config;
//   gcrl::sac::AgentOf<Env> agent(config, rng);  // nn::SacAgent<float, Env::obs_dim, Env::action_dim, 256, 256>
//   auto result = gcrl::algo::sac::train(env, agent, config, rng, observer);
#pragma once

#include "gcrl/core/error.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/sac_agent_types.hpp"
#include "gcrl/core/safetensors.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/core/transition_batch.hpp"

#include "gcrl/nn/sac_agent.hpp"
#include "gcrl/nn/tanh_gaussian.hpp"

#include "gcrl/env/environment.hpp"

#include "gcrl/algo/replay_buffer.hpp"
#include "gcrl/algo/sac.hpp"
#include "gcrl/algo/sac_agent_concept.hpp"
#include "gcrl/algo/training_events.hpp"

namespace gcrl::sac {

// The agent for an environment: sac::AgentOf<Env> is the default, float with 256 hidden units.
template <env::Environment Env, class S = float, int ActorHidden = 256, int CriticHidden = ActorHidden>
  requires env::ContinuousActions<Env>
using AgentOf = nn::SacAgent<S, Env::obs_dim, Env::action_dim, ActorHidden, CriticHidden>;

}  // namespace gcrl::sac
