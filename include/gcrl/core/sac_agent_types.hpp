// What SAC's learner (nn/sac_agent.hpp, also gcrl::nn::SacAgentConfig / SacUpdateStats) and
// SAC's training loop (algo/sac.hpp) share: the learner's settings and what one update
// measured. They live in core/ so that the loop can hold and pass them without including the
// learner, as the dependency rule asks (DESIGN.md): the loop reaches the learner only through
// algo::sac::AgentFor.
#pragma once

#include <cmath>
#include <optional>
#include <sstream>

#include "gcrl/core/error.hpp"

namespace gcrl {

namespace sac_detail {
// Throws "invalid <what>: <field> <rule> (found <found>)" unless ok.
template <class T>
void require_setting(bool ok, const char* what, const char* field, const char* rule, const T& found) {
  if (ok) return;
  std::ostringstream text;
  text << "invalid " << what << ": " << field << " " << rule << " (found " << found << ")";
  throw Error(text.str());
}
}  // namespace sac_detail

// The learner's settings, with the usual SAC defaults (cleanRL's and Stable-Baselines3's).
struct SacAgentConfig {
  int batch_size = 256;                      // rows of an update; its buffers are sized for it
  double actor_learning_rate = 3e-4;
  double critic_learning_rate = 3e-4;
  double alpha_learning_rate = 3e-4;
  double adam_epsilon = 1e-8;
  double gamma = 0.99;
  double tau = 0.005;                        // target update θ̄ ← (1 − τ)·θ̄ + τ·θ
  bool autotune_alpha = true;                // learn log α; otherwise α stays initial_alpha
  double initial_alpha = 1.0;                // read when the agent is built
  std::optional<double> target_entropy;      // H̄; unset: −action_dim

  void validate() const {
    auto require = [](bool ok, const char* field, const char* rule, auto found) {
      sac_detail::require_setting(ok, "SAC agent config", field, rule, found);
    };
    require(batch_size > 0, "batch_size", "must be positive", batch_size);
    require(actor_learning_rate > 0 && std::isfinite(actor_learning_rate), "actor_learning_rate", "must be positive",
            actor_learning_rate);
    require(critic_learning_rate > 0 && std::isfinite(critic_learning_rate), "critic_learning_rate",
            "must be positive", critic_learning_rate);
    require(alpha_learning_rate > 0 && std::isfinite(alpha_learning_rate), "alpha_learning_rate", "must be positive",
            alpha_learning_rate);
    require(adam_epsilon > 0, "adam_epsilon", "must be positive", adam_epsilon);
    require(gamma >= 0 && gamma <= 1, "gamma", "must be in [0, 1]", gamma);
    require(tau > 0 && tau <= 1, "tau", "must be in (0, 1]", tau);
    require(initial_alpha > 0 && std::isfinite(initial_alpha), "initial_alpha", "must be positive", initial_alpha);
    require(!target_entropy || std::isfinite(*target_entropy), "target_entropy", "must be finite",
            target_entropy.value_or(0.0));
  }
};

// What one update measured (losses before its steps).
struct SacUpdateStats {
  double critic_loss = 0.0;
  double actor_loss = 0.0;
  double alpha_loss = 0.0;
  double alpha = 0.0;            // the α the update used
  double mean_q = 0.0;           // mean Q_1(s, a) over the batch
  double mean_log_prob = 0.0;    // mean log π(ã|s): minus the policy's entropy estimate
};

}  // namespace gcrl
