// Exponential moving average (Polyak) update of a target network:
// θ_target ← τ·θ_target + (1 − τ)·θ_online, over the whole arena in one loop.
#pragma once

#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"

namespace gcrl::nn {

template <class S>
void ema_update(ParameterArena<S>& target, const ParameterArena<S>& online, double tau) {
  if (!target.same_layout(online)) throw Error("EMA update between models of different layouts");
  auto t = target.values();
  auto o = online.values();
  const auto keep = S(tau), take = S(1.0 - tau);
  for (std::size_t i = 0; i < t.size(); ++i) t[i] = keep * t[i] + take * o[i];
}

}  // namespace gcrl::nn
