// Gymnasium's scripted lunar-lander controller (`heuristic` in lunar_lander.py, reference
// box2d_envs.md §1.7): a PD law that tilts toward the pad and holds a descent profile
// hover_target = 0.55 |x|, then only brakes the fall once a leg touches. Gymnasium scores
// about 237 (discrete) and 284 (continuous) with it; it is the validation target of the port.
#pragma once

#include <algorithm>
#include <cmath>

#include "gcrl/core/tensor.hpp"
#include "gcrl/env/environment.hpp"

namespace gcrl::env {

// What the controller wants: positive angle_todo turns left (counter-clockwise), positive
// hover_todo pushes up.
struct LanderHeuristicTargets {
  double angle_todo = 0.0;
  double hover_todo = 0.0;
};

inline LanderHeuristicTargets lander_heuristic_targets(const Vec<double, 8>& s) {
  const double angle_target = std::clamp(0.5 * s[0] + 1.0 * s[2], -0.4, 0.4);  // more than 0.4 rad is bad
  const double hover_target = 0.55 * std::abs(s[0]);
  LanderHeuristicTargets targets;
  targets.angle_todo = 0.5 * (angle_target - s[4]) - 1.0 * s[5];
  targets.hover_todo = 0.5 * (hover_target - s[1]) - 0.5 * s[3];
  if (s[6] != 0.0 || s[7] != 0.0) {  // legs down: stop steering, only soften the touch-down
    targets.angle_todo = 0.0;
    targets.hover_todo = -0.5 * s[3];
  }
  return targets;
}

// 0 no-op, 1 left engine, 2 main engine, 3 right engine.
inline int lander_heuristic_discrete(const Vec<double, 8>& s) {
  const auto [angle_todo, hover_todo] = lander_heuristic_targets(s);
  if (hover_todo > std::abs(angle_todo) && hover_todo > 0.05) return 2;
  if (angle_todo < -0.05) return 3;
  if (angle_todo > 0.05) return 1;
  return 0;
}

// (main throttle, side throttle), each in [-1, 1].
inline Vec<double, 2> lander_heuristic_continuous(const Vec<double, 8>& s) {
  const auto [angle_todo, hover_todo] = lander_heuristic_targets(s);
  return Vec<double, 2>(std::clamp(20.0 * hover_todo - 1.0, -1.0, 1.0), std::clamp(-20.0 * angle_todo, -1.0, 1.0));
}

// The controller's action in Env's own action space.
template <class Env>
typename Env::Action lander_heuristic(const Vec<double, 8>& s) {
  if constexpr (DiscreteActions<Env>) return lander_heuristic_discrete(s);
  else return lander_heuristic_continuous(s);
}

}  // namespace gcrl::env
