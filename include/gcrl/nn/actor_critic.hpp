// Actor-critic policies for PPO, after cleanRL's ppo.py / ppo_continuous_action.py (the
// reference's, SPEC.md Arc 3, reference §4.3): separate actor and critic MLPs
// ObsDim → Hidden → tanh → Hidden → tanh → out, orthogonally initialised with gain √2 on the
// hidden layers, 0.01 on the actor's output and 1.0 on the critic's, biases 0.
//
//   CategoricalActorCritic   discrete actions, a softmax over the actor's logits
//   GaussianActorCritic      continuous actions, a diagonal Gaussian with the actor's mean and
//                            a state-independent log standard deviation ("actor_logstd", init 0)
//
// Both offer what algo::ppo needs: act(observation, rng) (a sample, its log-probability and
// the value), value(observation), and for an update evaluate(observations, actions, ...)
// (log-probabilities, entropies and values of a batch) followed by backward(dlog_prob,
// dentropy, dvalue), which accumulates the parameter gradients of any loss written in terms
// of those three per-sample quantities. Tensor names follow cleanRL's state_dict
// ("actor.0.weight", "critic.4.bias", "actor_mean.2.weight", "actor_logstd").
#pragma once

#include <cassert>
#include <cmath>
#include <numbers>
#include <span>
#include <string>
#include <vector>

#include "gcrl/core/categorical.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/mlp.hpp"
#include "gcrl/nn/orthogonal_init.hpp"

namespace gcrl::nn {

namespace detail {

template <class S, int ObsDim, int Hidden, int Out>
using ActorCriticMlp = Mlp<S, Tanh, ObsDim, Hidden, Hidden, Out>;

// Gains √2, √2, output_gain (cleanRL's layer_init).
template <class Net>
void orthogonal_init_mlp(Net& net, double output_gain, Rng& rng) {
  orthogonal_init(net.template layer<0>(), std::numbers::sqrt2, rng);
  orthogonal_init(net.template layer<1>(), std::numbers::sqrt2, rng);
  orthogonal_init(net.template layer<2>(), output_gain, rng);
}

template <class S, int D>
void load_row(Rows<S, D>& rows, const Vec<double, D>& observation) {
  rows.resize(1, D);
  for (int i = 0; i < D; ++i) rows(0, i) = S(observation[i]);
}

}  // namespace detail

template <class S, int ObsDim, int NumActions, int Hidden = 64>
class CategoricalActorCritic {
 public:
  using Scalar = S;
  static constexpr int obs_dim = ObsDim;
  static constexpr int num_actions = NumActions;
  static constexpr int hidden = Hidden;
  using Action = int;
  using Observation = Vec<double, ObsDim>;
  using Actor = detail::ActorCriticMlp<S, ObsDim, Hidden, NumActions>;
  using Critic = detail::ActorCriticMlp<S, ObsDim, Hidden, 1>;
  static constexpr std::size_t arena_size = Actor::arena_size + Critic::arena_size;

  struct Sample {
    Action action = 0;
    double log_prob = 0.0;
    double value = 0.0;
  };

  explicit CategoricalActorCritic(Rng& rng) : arena_(arena_size), actor_(arena_, "actor"), critic_(arena_, "critic") {
    detail::orthogonal_init_mlp(actor_, 0.01, rng);
    detail::orthogonal_init_mlp(critic_, 1.0, rng);
  }

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }

  // One observation: a draw from the softmax, its log-probability, and V(s).
  Sample act(const Observation& observation, Rng& rng) {
    const auto& logits = actor_logits(observation);
    Sample sample;
    sample.action = sample_softmax(logits.row(0), rng);
    sample.log_prob = log_softmax_at(logits.row(0), sample.action);
    sample.value = value(observation);
    return sample;
  }
  Action greedy_action(const Observation& observation) { return argmax(actor_logits(observation).row(0)); }
  double value(const Observation& observation) {
    detail::load_row(single_, observation);
    return double(critic_.forward(single_, single_critic_)(0, 0));
  }

  // observations: B × ObsDim, actions: B  →  log π(a|s), H[π(·|s)], V(s), each B.
  // Keeps the batch for backward.
  void evaluate(const Rows<S, ObsDim>& observations, std::span<const Action> actions, std::vector<double>& log_prob,
                std::vector<double>& entropy, std::vector<double>& value) {
    const auto batch = static_cast<std::size_t>(observations.rows());
    assert(actions.size() == batch);
    observations_ = observations;
    actions_.assign(actions.begin(), actions.end());
    const auto& logits = actor_.forward(observations_, actor_ws_);
    const auto& values = critic_.forward(observations_, critic_ws_);
    log_prob.resize(batch);
    entropy.resize(batch);
    value.resize(batch);
    for (std::size_t r = 0; r < batch; ++r) {
      const auto row = logits.row(Eigen::Index(r));
      log_prob[r] = log_softmax_at(row, actions[r]);
      entropy[r] = softmax_entropy(row);
      value[r] = double(values(Eigen::Index(r), 0));
    }
  }

  // dlog_prob, dentropy, dvalue: B each, the loss's derivatives w.r.t. evaluate's outputs.
  // dlogits = dlogp·(onehot − p) − dH·p⊙(log p + H); accumulates the parameter gradients.
  void backward(std::span<const double> dlog_prob, std::span<const double> dentropy, std::span<const double> dvalue) {
    const auto batch = observations_.rows();
    const auto& logits = actor_ws_.output();
    auto& dlogits = actor_ws_.output_gradient();
    dlogits.resize(batch, NumActions);
    for (Eigen::Index r = 0; r < batch; ++r) {
      const auto i = std::size_t(r);
      const double max_logit = double(logits.row(r).maxCoeff());
      double total = 0.0;
      for (int a = 0; a < NumActions; ++a) total += std::exp(double(logits(r, a)) - max_logit);
      const double log_total = std::log(total) + max_logit;
      double entropy = 0.0;
      for (int a = 0; a < NumActions; ++a) {
        const double log_p = double(logits(r, a)) - log_total;
        entropy -= std::exp(log_p) * log_p;
      }
      for (int a = 0; a < NumActions; ++a) {
        const double log_p = double(logits(r, a)) - log_total;
        const double p = std::exp(log_p);
        const double onehot = a == actions_[i] ? 1.0 : 0.0;
        dlogits(r, a) = S(dlog_prob[i] * (onehot - p) - dentropy[i] * p * (log_p + entropy));
      }
    }
    actor_.backward(observations_, actor_ws_, nullptr);
    auto& dvalues = critic_ws_.output_gradient();
    dvalues.resize(batch, 1);
    for (Eigen::Index r = 0; r < batch; ++r) dvalues(r, 0) = S(dvalue[std::size_t(r)]);
    critic_.backward(observations_, critic_ws_, nullptr);
  }

  Actor& actor() { return actor_; }
  Critic& critic() { return critic_; }

 private:
  template <class Row>
  static double log_softmax_at(const Row& logits, int action) {
    const double max_logit = double(logits.maxCoeff());
    double total = 0.0;
    for (Eigen::Index a = 0; a < logits.size(); ++a) total += std::exp(double(logits(a)) - max_logit);
    return double(logits(action)) - max_logit - std::log(total);
  }
  const Rows<S, NumActions>& actor_logits(const Observation& observation) {
    detail::load_row(single_, observation);
    return actor_.forward(single_, single_actor_);
  }

  ParameterArena<S> arena_;
  Actor actor_;
  Critic critic_;
  Rows<S, ObsDim> single_;
  typename Actor::Workspace single_actor_, actor_ws_;
  typename Critic::Workspace single_critic_, critic_ws_;
  Rows<S, ObsDim> observations_;
  std::vector<Action> actions_;
};

template <class S, int ObsDim, int ActionDim, int Hidden = 64>
class GaussianActorCritic {
 public:
  using Scalar = S;
  static constexpr int obs_dim = ObsDim;
  static constexpr int action_dim = ActionDim;
  static constexpr int hidden = Hidden;
  using Action = Vec<double, ActionDim>;
  using Observation = Vec<double, ObsDim>;
  using Actor = detail::ActorCriticMlp<S, ObsDim, Hidden, ActionDim>;
  using Critic = detail::ActorCriticMlp<S, ObsDim, Hidden, 1>;
  static constexpr std::size_t arena_size =
      Actor::arena_size + Critic::arena_size + ParameterArena<S>::footprint(ActionDim);
  static constexpr double half_log_two_pi = 0.91893853320467274178;  // ½·log(2π)

  struct Sample {
    Action action = Action::Zero();
    double log_prob = 0.0;
    double value = 0.0;
  };

  // cleanRL's order: critic, actor_mean, actor_logstd.
  explicit GaussianActorCritic(Rng& rng)
      : arena_(arena_size), critic_(arena_, "critic"), actor_(arena_, "actor_mean"),
        log_std_(arena_.take("actor_logstd", {1, ActionDim})) {
    detail::orthogonal_init_mlp(critic_, 1.0, rng);
    detail::orthogonal_init_mlp(actor_, 0.01, rng);
    for (int j = 0; j < ActionDim; ++j) log_std_.value[j] = S(0);
  }

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }

  // A draw from N(μ(s), σ²) (not clipped: the environment clamps to its box, as Gymnasium's
  // ClipAction wrapper in cleanRL), its log-density, and V(s).
  Sample act(const Observation& observation, Rng& rng) {
    const auto mean = this->mean(observation);
    Sample sample;
    for (int j = 0; j < ActionDim; ++j) sample.action[j] = mean[j] + std::exp(double(log_std_.value[j])) * rng.normal();
    sample.log_prob = log_density(mean, sample.action);
    sample.value = value(observation);
    return sample;
  }
  Action greedy_action(const Observation& observation) { return mean(observation); }
  Action mean(const Observation& observation) {
    detail::load_row(single_, observation);
    const auto& out = actor_.forward(single_, single_actor_);
    Action mean;
    for (int j = 0; j < ActionDim; ++j) mean[j] = double(out(0, j));
    return mean;
  }
  double value(const Observation& observation) {
    detail::load_row(single_, observation);
    return double(critic_.forward(single_, single_critic_)(0, 0));
  }

  void evaluate(const Rows<S, ObsDim>& observations, std::span<const Action> actions, std::vector<double>& log_prob,
                std::vector<double>& entropy, std::vector<double>& value) {
    const auto batch = static_cast<std::size_t>(observations.rows());
    assert(actions.size() == batch);
    observations_ = observations;
    actions_.assign(actions.begin(), actions.end());
    const auto& means = actor_.forward(observations_, actor_ws_);
    const auto& values = critic_.forward(observations_, critic_ws_);
    log_prob.resize(batch);
    entropy.resize(batch);
    value.resize(batch);
    double entropy_per_sample = 0.0;
    for (int j = 0; j < ActionDim; ++j) entropy_per_sample += 0.5 + half_log_two_pi + double(log_std_.value[j]);
    for (std::size_t r = 0; r < batch; ++r) {
      Action mean;
      for (int j = 0; j < ActionDim; ++j) mean[j] = double(means(Eigen::Index(r), j));
      log_prob[r] = log_density(mean, actions[r]);
      entropy[r] = entropy_per_sample;
      value[r] = double(values(Eigen::Index(r), 0));
    }
  }

  // dμ = dlogp·(a − μ)/σ², dlogσ += dlogp·(((a − μ)/σ)² − 1) + dH.
  void backward(std::span<const double> dlog_prob, std::span<const double> dentropy, std::span<const double> dvalue) {
    const auto batch = observations_.rows();
    const auto& means = actor_ws_.output();
    auto& dmeans = actor_ws_.output_gradient();
    dmeans.resize(batch, ActionDim);
    for (Eigen::Index r = 0; r < batch; ++r) {
      const auto i = std::size_t(r);
      for (int j = 0; j < ActionDim; ++j) {
        const double sigma = std::exp(double(log_std_.value[j]));
        const double z = (actions_[i][j] - double(means(r, j))) / sigma;
        dmeans(r, j) = S(dlog_prob[i] * z / sigma);
        log_std_.grad[j] += S(dlog_prob[i] * (z * z - 1.0) + dentropy[i]);
      }
    }
    actor_.backward(observations_, actor_ws_, nullptr);
    auto& dvalues = critic_ws_.output_gradient();
    dvalues.resize(batch, 1);
    for (Eigen::Index r = 0; r < batch; ++r) dvalues(r, 0) = S(dvalue[std::size_t(r)]);
    critic_.backward(observations_, critic_ws_, nullptr);
  }

  double log_std(int j) const { return double(log_std_.value[j]); }

 private:
  double log_density(const Action& mean, const Action& action) const {
    double total = 0.0;
    for (int j = 0; j < ActionDim; ++j) {
      const double log_sigma = double(log_std_.value[j]);
      const double z = (action[j] - mean[j]) / std::exp(log_sigma);
      total += -0.5 * z * z - log_sigma - half_log_two_pi;
    }
    return total;
  }

  ParameterArena<S> arena_;
  Critic critic_;
  Actor actor_;
  typename ParameterArena<S>::Slice log_std_;
  Rows<S, ObsDim> single_;
  typename Actor::Workspace single_actor_, actor_ws_;
  typename Critic::Workspace single_critic_, critic_ws_;
  Rows<S, ObsDim> observations_;
  std::vector<Action> actions_;
};

}  // namespace gcrl::nn
