// Detects a policy that has collapsed to one constant action: nearly every greedy decision
// picks the same action and the softmax is nearly one-hot. A falling loss can hide this (the
// policy grows confident on the majority action), so evaluations check it explicitly.
// A policy that is confident but picks different actions for different goals is healthy.
// ignores_goal detects the other failure: varied actions that do not depend on the goal.
#pragma once

#include <cmath>

#include "gcrl/algo/evaluate.hpp"

namespace gcrl::algo {

struct CollapseCriteria {
  // A goal-reaching policy needs several actions. Healthy runs recorded in docs/runs/ reach at
  // most 68% on one action (pointmass-empty, a straight-line task); the goal-blind full decoder
  // with argmax collection, collapsed, takes 72–91% (docs/results.md, session 12).
  double top_action_share = 0.75;
  // 10% of the uniform entropy log(A): with 9 actions (0.22 nats) the chosen action holds
  // about 97% of the probability, i.e. the policy no longer hesitates at all.
  double entropy_fraction = 0.1;
  // A goal-reaching policy must act differently toward different goals. Below this share of
  // decisions changing toward another goal, the policy counts as ignoring its goal. Trained
  // healthy runs recorded in docs/runs/ reach 0.49-0.95; the goal-last full decoder gives 0.
  double goal_sensitivity = 0.05;
};

// True when the most frequent action is at least criteria.top_action_share of those taken
// AND the mean entropy is below criteria.entropy_fraction * log(num_actions). An evaluation
// with no decisions, or an environment with a single action, never counts as collapsed.
inline bool collapsed(const EvaluationResult& result, int num_actions, const CollapseCriteria& criteria = {}) {
  if (num_actions < 2 || result.episodes <= 0 || result.top_action_share <= 0.0) return false;
  return result.top_action_share >= criteria.top_action_share &&
         result.action_entropy < criteria.entropy_fraction * std::log(double(num_actions));
}

// True when the greedy action toward another goal differs in fewer than
// criteria.goal_sensitivity of the decisions: the policy acts as if it had no goal, however
// varied its actions (the goal-last full decoder, whose queries cannot see the goal, gives 0).
inline bool ignores_goal(const EvaluationResult& result, int num_actions, const CollapseCriteria& criteria = {}) {
  if (num_actions < 2 || result.episodes <= 0) return false;
  return result.goal_sensitivity < criteria.goal_sensitivity;
}

}  // namespace gcrl::algo
