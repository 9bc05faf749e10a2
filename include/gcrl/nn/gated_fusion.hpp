// Gated goal fusion ("MM-TOC" attention plus gate; the report's eqs. 25–26, §2.3 of
// reference/gcsl_and_report_code.md): every token of a sequence attends to that sequence's
// goal token(s), and a learned elementwise gate mixes the attended token back in,
//   A    = MultiHeadAttention(query = H_s, key = value = goal tokens)      (attn + out_proj "fc")
//   H_ga = LayerNorm(H_s + Dropout(A))                                     (residual on the query)
//   λ    = σ(W_s·H_s + b_s + W_ga·H_ga + b_ga)                             (elementwise over d)
//   H    = (1 − λ) ⊙ H_s + λ ⊙ H_ga.
// GatedFusionForm::Plain is instead torch_bench.py's GatedFusion module (workload d), kept so
// the speed comparison is like for like: H_ga = A (no residual, LayerNorm or dropout) and
// λ = σ(W_l·H + b_l + W_v·A) with W_v bias-free.
//
// Layout (goal_fusion.hpp's call shape): tokens (B·T) × D, row b·T + t; goal tokens
// (B·Lg) × D, row b·Lg + j, with Lg = goal.rows() / B chosen at run time (the report: Lg = 1;
// the Decision Transformer variant: K return tokens). Heads split d_model as torch does
// (head_dim = D / Heads; with one head d_k = d_v = d, as in the report).
//
// Single key (Lg = 1): the attention weight is exactly 1, so A is out_proj(W_v·g + b_v),
// one row per sequence broadcast over its T tokens: W_q, W_k and the attention kernels drop
// out, and their gradients are exactly zero. A few keys (H·Lg ≤ D/2): the D × D projections
// are folded into the keys and values once per sequence, leaving H·Lg-wide products per
// token. Otherwise MultiHeadAttention's cross-attention. All three are exact (GatedFusionPath;
// set_path forces one, and the tests compare them).
//
// Tensors (PyTorch state_dict names, shapes as torch stores them):
//   <name>.attn.in_proj_weight [3D × D]   [W_q; W_k; W_v] (torch_bench: [q.weight; kv.weight])
//   <name>.attn.in_proj_bias   [3D]       [b_q; b_k; b_v]
//   <name>.attn.out_proj.weight, .bias    fc (torch_bench: o)
//   <name>.norm.weight, .bias [D]         the residual LayerNorm (Report only)
//   <name>.gate_state.weight, .bias       W_s, b_s (torch_bench: W_l)
//   <name>.gate_attended.weight [, .bias] W_ga, b_ga (torch_bench: W_v, no bias)
// Initialisation (init_default): Report as the report's mha.py, W_q, W_k, W_v ~ N(0, √(2/(d + d_k))),
// fc Xavier-normal, every bias and the gate linears as nn.Linear's default, LayerNorm 1/0;
// Plain as torch_bench.py's nn.Linear defaults.
//
// Dropout (Report, default p = 0.1 as the report) acts in training mode only (set_training);
// its stream is the layer's own. The report's mha.py also drops attention weights; that is
// not modelled (with one key it would zero whole attended rows).
//
// forward is const (the GoalFusion concept); the attention and dropout members are mutable
// because their forwards advance a random stream. Steady state allocates nothing.
#pragma once

#include <algorithm>
#include <cassert>
#include <cmath>
#include <string>
#include <type_traits>

#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/attention.hpp"
#include "gcrl/nn/attention_mask.hpp"
#include "gcrl/nn/dropout.hpp"
#include "gcrl/nn/gemm.hpp"
#include "gcrl/nn/layer_norm.hpp"

namespace gcrl::nn {

// How the attention is computed (all exact, they agree to rounding):
//   SingleKey  Lg = 1: A = out_proj(W_v·g + b_v) per sequence, broadcast over its tokens.
//   FewKeys    small H·Lg: the projections are folded into the keys and values once per
//              sequence (scores = H_s·(W_qᵀk̃)/√d_head + b_q·k̃/√d_head, A = P·(ṽ·W_oᵀ) + b_o, k̃ and ṽ
//              the head-h blocks of K and V), so no D × D product per token remains.
//   General    MultiHeadAttention's cross-attention.
//   Auto       SingleKey for Lg = 1, FewKeys while H·Lg ≤ D/2, else General.
enum class GatedFusionPath { Auto, SingleKey, FewKeys, General };

enum class GatedFusionForm {
  Report,  // eqs. 25–26: residual LayerNorm, dropout, biased gate on H_s and H_ga
  Plain,   // torch_bench.py workload d: H_ga = attention output, W_v without bias
};

template <class S, int DModel, int Heads = 1, GatedFusionForm Form = GatedFusionForm::Report>
class GatedFusion {
  static constexpr bool report = Form == GatedFusionForm::Report;
  struct NoNorm {
    struct Workspace {};
    static constexpr std::size_t arena_size = 0;
    NoNorm(ParameterArena<S>&, const std::string&) {}
    void init_default() {}
  };

 public:
  using Scalar = S;
  static constexpr int d_model = DModel;
  static constexpr int goal_dim = DModel;  // goal tokens live in the model's width
  static constexpr int heads = Heads;
  static constexpr GatedFusionForm form = Form;
  using Attention = MultiHeadAttention<S, DModel, Heads>;
  using Norm = std::conditional_t<report, LayerNorm<S, DModel>, NoNorm>;
  static constexpr std::size_t matrix_size = ParameterArena<S>::footprint(std::size_t(DModel) * DModel);
  static constexpr std::size_t vector_size = ParameterArena<S>::footprint(DModel);
  static constexpr std::size_t arena_size =
      Attention::arena_size + Norm::arena_size + 2 * matrix_size + (report ? 2 : 1) * vector_size;

  using Weight = Eigen::Map<Fixed<S, DModel, DModel>, Eigen::Aligned64>;
  using Table = Eigen::Matrix<S, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
  // Auto takes the few-keys path while H·Lg is at most this (its per-token work is ~H·Lg/D
  // of the general path's projections).
  static constexpr int few_keys_max = DModel / 2;
  using Bias = Eigen::Map<RowVec<S, DModel>, Eigen::Aligned64>;

  struct Workspace {
    typename Attention::Workspace attention;  // general path
    Rows<S, DModel> value;                    // single key: B × D, W_v·g + b_v
    Rows<S, DModel> attended;                 // single key: B × D, A per sequence
    Rows<S, DModel> attended_gate;            // Plain, single key: B × D, W_v·A per sequence
    Rows<S, DModel> residual;                 // Report: (B·T) × D, H_s + Dropout(A)
    typename Dropout<S, DModel>::Workspace dropout;
    typename Norm::Workspace norm;
    Rows<S, DModel> normed;                   // Report: H_ga
    Rows<S, DModel> gate;                     // λ
    // backward
    Rows<S, DModel> d_pre_gate;               // dλ ⊙ λ(1 − λ)
    Rows<S, DModel> d_fused;                  // d H_ga, then d(residual)
    Rows<S, DModel> d_attended_sum;           // single key: B × D, Σ_t dA
    Rows<S, DModel> d_value;                  // single key: B × D
    Rows<S, DModel> d_query;                  // general path: d H_s through the attention
    int batch = 0;
    int steps = 0;
    int goal_tokens = 0;
    GatedFusionPath path = GatedFusionPath::Auto;  // the path the last forward took
    // few keys: per sequence b, rows r = b·H·Lg + h·Lg + j of key/value j as head h sees it
    Rows<S, 2 * DModel> kv;                   // (B·Lg) × 2D: [K | V] of every goal token
    Rows<S, DModel> key_blocks;               // (B·H·Lg) × D: k̃_r, K's head-h block, zeros elsewhere
    Rows<S, DModel> value_blocks;             // ṽ_r likewise
    Rows<S, DModel> query_keys;               // K̃ = k̃·W_q / √d_head: scores = H_s·K̃ᵀ + β
    Rows<S, DModel> output_values;            // Ũ = ṽ·W_oᵀ: A = P·Ũ + b_o
    Rows<S, DModel> gate_values;              // Plain: Ũ·W_vᵀ
    Eigen::Matrix<S, Eigen::Dynamic, 1> key_bias;  // β = k̃·b_q / √d_head
    Table probs;                              // (B·T) × (H·Lg): attention weights P
    Rows<S, DModel> attended_tokens;          // (B·T) × D: A
    Table d_probs;
    Rows<S, DModel> d_query_keys, d_output_values, d_gate_values, d_blocks;
    Eigen::Matrix<S, Eigen::Dynamic, 1> d_key_bias;
    Rows<S, 2 * DModel> d_kv;
  };

  GatedFusion(ParameterArena<S>& arena, const std::string& name, double dropout = report ? 0.1 : 0.0,
              Rng rng = Rng(0))
      : attention(arena, name + ".attn"),
        norm(arena, name + ".norm"),
        gate_state(arena, name + ".gate_state", true),
        gate_attended(arena, name + ".gate_attended", report),
        dropout_(dropout, rng) {}

  void init_default(Rng& rng) {
    const auto uniform = [&](auto& tensor, double bound) {
      for (Eigen::Index i = 0; i < tensor.size(); ++i) tensor.data()[i] = S(rng.uniform(-bound, bound));
    };
    const auto normal = [&](S* data, Eigen::Index size, double stddev) {
      for (Eigen::Index i = 0; i < size; ++i) data[i] = S(rng.normal(0.0, stddev));
    };
    const double linear_bound = 1.0 / std::sqrt(double(DModel));  // nn.Linear(D, ·)
    if constexpr (report) {
      constexpr int head_dim = DModel / Heads;
      normal(attention.in_proj_weight.data(), attention.in_proj_weight.size(), std::sqrt(2.0 / (DModel + head_dim)));
      normal(attention.out_proj_weight.data(), attention.out_proj_weight.size(), std::sqrt(2.0 / (2.0 * DModel)));
      norm.init_default();
    } else {
      uniform(attention.in_proj_weight, linear_bound);
      uniform(attention.out_proj_weight, linear_bound);
    }
    uniform(attention.in_proj_bias, linear_bound);
    uniform(attention.out_proj_bias, linear_bound);
    uniform(gate_state.weight, linear_bound);
    uniform(gate_state.bias, linear_bound);
    uniform(gate_attended.weight, linear_bound);
    if constexpr (report) uniform(gate_attended.bias, linear_bound);
  }

  void set_training(bool training) { dropout_.set_training(training); }
  bool training() const { return dropout_.training(); }
  Rng& dropout_rng() { return dropout_.rng(); }
  // Auto (the default) picks by the number of goal tokens; the others force a path where it
  // applies (SingleKey needs Lg = 1; the tests compare the paths).
  void set_path(GatedFusionPath path) { path_ = path; }
  GatedFusionPath path() const { return path_; }
  // The path a forward with Lg goal tokens per sequence takes.
  GatedFusionPath path_for(int goal_tokens) const {
    if (path_ == GatedFusionPath::SingleKey && goal_tokens == 1) return GatedFusionPath::SingleKey;
    if (path_ == GatedFusionPath::FewKeys || path_ == GatedFusionPath::General) return path_;
    if (goal_tokens == 1) return GatedFusionPath::SingleKey;
    return Heads * goal_tokens <= few_keys_max ? GatedFusionPath::FewKeys : GatedFusionPath::General;
  }

  // tokens: (B·T) × D, goal: (B·Lg) × D  →  out: (B·T) × D
  void forward(const Rows<S, DModel>& tokens, const Rows<S, DModel>& goal, int batch, int steps,
               Rows<S, DModel>& out, Workspace& ws) const {
    assert(batch >= 1 && steps >= 1 && tokens.rows() == Eigen::Index(batch) * steps);
    assert(goal.rows() % batch == 0 && goal.rows() >= batch);
    assert(&out != &tokens);
    const int rows = batch * steps;
    ws.batch = batch;
    ws.steps = steps;
    ws.goal_tokens = static_cast<int>(goal.rows() / batch);
    ws.path = path_for(ws.goal_tokens);
    const bool single_key = ws.path == GatedFusionPath::SingleKey;
    constexpr int D = DModel;
    // A: per sequence (single key) or per token.
    const Rows<S, D>* attended = nullptr;
    if (single_key) {
      broadcast_projection(goal, attention.in_proj_weight.data() + 2 * D * D, attention.in_proj_bias.data() + 2 * D,
                           ws.value);
      broadcast_projection(ws.value, attention.out_proj_weight.data(), attention.out_proj_bias.data(), ws.attended);
    } else if (ws.path == GatedFusionPath::FewKeys) {
      few_keys_forward(tokens, goal, ws);
      attended = &ws.attended_tokens;
    } else {
      attended = &attention.forward(tokens, goal, batch, AttentionMask{}, ws.attention);
    }
    // The gate's pre-activation, into ws.gate.
    auto& gate = ws.gate;
    gate.resize(rows, D);
    if constexpr (report) {
      const RowVec<S, D> biases = gate_state.bias + gate_attended.bias;
      gate.rowwise() = biases;
    } else {
      gate.rowwise() = gate_state.bias;
    }
    gemm<S>(Trans::No, Trans::Yes, rows, D, D, S(1), tokens.data(), D, gate_state.weight.data(), D, S(1), gate.data(),
            D);
    out.resize(rows, D);
    if constexpr (report) {
      auto& residual = ws.residual;
      residual.resize(rows, D);
      if (single_key && !(dropout_.training() && dropout_.probability() > 0.0)) {  // one pass: H_s + A
        ws.dropout.active = false;
        for (int b = 0; b < batch; ++b)
          for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r)
            residual.row(r) = tokens.row(r) + ws.attended.row(b);
      } else {
        if (single_key) {
          for (int b = 0; b < batch; ++b)
            residual.middleRows(Eigen::Index(b) * steps, steps).rowwise() = ws.attended.row(b);
          dropout_.forward(residual, residual, ws.dropout);
        } else {
          dropout_.forward(*attended, residual, ws.dropout);
        }
        residual += tokens;
      }
      norm.forward(residual, ws.normed, ws.norm);
      gemm<S>(Trans::No, Trans::Yes, rows, D, D, S(1), ws.normed.data(), D, gate_attended.weight.data(), D, S(1),
              gate.data(), D);
      sigmoid_in_place(gate);
      out.array() = tokens.array() + gate.array() * (ws.normed.array() - tokens.array());
    } else if (single_key) {
      // W_v·A once per sequence.
      auto& attended_gate = ws.attended_gate;
      attended_gate.resize(batch, D);
      gemm<S>(Trans::No, Trans::Yes, batch, D, D, S(1), ws.attended.data(), D, gate_attended.weight.data(), D, S(0),
              attended_gate.data(), D);
      for (int b = 0; b < batch; ++b) {
        const auto a = ws.attended.row(b).array();
        const auto c = attended_gate.row(b).array();
        for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) {
          const auto lambda = S(1) / (S(1) + (-(gate.row(r).array() + c)).exp());
          gate.row(r).array() = lambda;
          out.row(r).array() = tokens.row(r).array() + gate.row(r).array() * (a - tokens.row(r).array());
        }
      }
    } else {
      if (ws.path == GatedFusionPath::FewKeys) {
        // W_v·A = P·(Ũ W_vᵀ) + W_v·b_o: Lg·H columns per token instead of a D × D product.
        const int hl = Heads * ws.goal_tokens;
        for (int b = 0; b < batch; ++b)
          gemm<S>(Trans::No, Trans::No, steps, D, hl, S(1), ws.probs.data() + std::ptrdiff_t(b) * steps * hl, hl,
                  ws.gate_values.data() + std::ptrdiff_t(b) * hl * D, D, S(1),
                  gate.data() + std::ptrdiff_t(b) * steps * D, D);
        RowVec<S, D> projected_bias;
        gemm<S>(Trans::No, Trans::Yes, 1, D, D, S(1), attention.out_proj_bias.data(), D, gate_attended.weight.data(), D,
                S(0), projected_bias.data(), D);
        gate.rowwise() += projected_bias;
      } else {
        gemm<S>(Trans::No, Trans::Yes, rows, D, D, S(1), attended->data(), D, gate_attended.weight.data(), D, S(1),
                gate.data(), D);
      }
      sigmoid_in_place(gate);
      out.array() = tokens.array() + gate.array() * (attended->array() - tokens.array());
    }
  }

  // dout: (B·T) × D  →  dtokens: (B·T) × D, dgoal: (B·Lg) × D (each skipped when null,
  // overwritten); accumulates every parameter gradient. Takes forward's inputs again.
  void backward(const Rows<S, DModel>& tokens, const Rows<S, DModel>& goal, const Rows<S, DModel>& dout,
                Workspace& ws, Rows<S, DModel>* dtokens, Rows<S, DModel>* dgoal) {
    constexpr int D = DModel;
    const int batch = ws.batch, steps = ws.steps, rows = batch * steps;
    assert(dout.rows() == rows && tokens.rows() == rows && goal.rows() == Eigen::Index(batch) * ws.goal_tokens);
    const bool single_key = ws.path == GatedFusionPath::SingleKey, few_keys = ws.path == GatedFusionPath::FewKeys;
    const Rows<S, D>& gate = ws.gate;
    // H_ga: the normed tokens (Report) or A (Plain; per sequence when single key).
    auto& d_pre = ws.d_pre_gate;
    auto& d_fused = ws.d_fused;  // d H_ga
    d_pre.resize(rows, D);
    d_fused.resize(rows, D);
    RowVec<S, D> d_pre_sum = RowVec<S, D>::Zero();
    if (dtokens) dtokens->resize(rows, D);
    if (report || !single_key) {
      // One pass: dz = dout ⊙ (H_ga − H_s) ⊙ λ(1 − λ), d H_ga = dout ⊙ λ, dH_s = dout ⊙ (1 − λ), Σ dz.
      const Rows<S, D>& fused = report ? ws.normed : few_keys ? ws.attended_tokens : ws.attention.output;
      for (Eigen::Index r = 0; r < rows; ++r) {
        const auto lambda = gate.row(r).array();
        const auto upstream = dout.row(r).array();
        d_pre.row(r).array() = upstream * (fused.row(r).array() - tokens.row(r).array()) * lambda * (S(1) - lambda);
        d_fused.row(r).array() = upstream * lambda;
        if (dtokens) dtokens->row(r).array() = upstream - d_fused.row(r).array();
        d_pre_sum += d_pre.row(r);
      }
    } else {
      for (int b = 0; b < batch; ++b) {
        const auto a = ws.attended.row(b).array();
        for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) {
          d_pre.row(r).array() = dout.row(r).array() * (a - tokens.row(r).array()) * gate.row(r).array() *
                                 (S(1) - gate.row(r).array());
          d_fused.row(r).array() = dout.row(r).array() * gate.row(r).array();
          if (dtokens) dtokens->row(r).array() = dout.row(r).array() - d_fused.row(r).array();
          d_pre_sum += d_pre.row(r);
        }
      }
    }
    // Gate on H_s: dW_s += dzᵀ·H_s, db_s += Σ dz; dH_s = dout ⊙ (1 − λ) + dz·W_s.
    gemm<S>(Trans::Yes, Trans::No, D, D, rows, S(1), d_pre.data(), D, tokens.data(), D, S(1),
            gate_state.weight_grad.data(), D);
    gate_state.bias_grad += d_pre_sum;
    if (dtokens)
      gemm<S>(Trans::No, Trans::No, rows, D, D, S(1), d_pre.data(), D, gate_state.weight.data(), D, S(1),
              dtokens->data(), D);
    auto& d_attended_sum = ws.d_attended_sum;
    if constexpr (report) {
      // Gate on H_ga, then the LayerNorm and the residual.
      gemm<S>(Trans::Yes, Trans::No, D, D, rows, S(1), d_pre.data(), D, ws.normed.data(), D, S(1),
              gate_attended.weight_grad.data(), D);
      gate_attended.bias_grad += d_pre_sum;
      gemm<S>(Trans::No, Trans::No, rows, D, D, S(1), d_pre.data(), D, gate_attended.weight.data(), D, S(1),
              d_fused.data(), D);
      norm.backward(ws.residual, d_fused, ws.norm, &d_fused);  // d fused → d residual
      if (single_key && !ws.dropout.active) {
        // One pass: dH_s += d residual, and Σ_t dA per sequence.
        d_attended_sum.resize(batch, D);
        for (int b = 0; b < batch; ++b) {
          RowVec<S, D> sum = RowVec<S, D>::Zero();
          for (Eigen::Index r = Eigen::Index(b) * steps, end = r + steps; r < end; ++r) {
            sum += d_fused.row(r);
            if (dtokens) dtokens->row(r) += d_fused.row(r);
          }
          d_attended_sum.row(b) = sum;
        }
      } else {
        if (dtokens) *dtokens += d_fused;
        Dropout<S, D>::backward(d_fused, ws.dropout, d_fused);  // → d A per token
        if (single_key) sum_over_steps(d_fused, batch, steps, d_attended_sum);
      }
    } else if (single_key) {
      // c = W_v·A per sequence: dW_v += (Σ_t dz)ᵀ·A, dA += (Σ_t dz)·W_v.
      sum_over_steps(d_pre, batch, steps, ws.d_value);
      gemm<S>(Trans::Yes, Trans::No, D, D, batch, S(1), ws.d_value.data(), D, ws.attended.data(), D, S(1),
              gate_attended.weight_grad.data(), D);
      sum_over_steps(d_fused, batch, steps, d_attended_sum);
      gemm<S>(Trans::No, Trans::No, batch, D, D, S(1), ws.d_value.data(), D, gate_attended.weight.data(), D, S(1),
              d_attended_sum.data(), D);
    } else if (!few_keys) {
      gemm<S>(Trans::Yes, Trans::No, D, D, rows, S(1), d_pre.data(), D, ws.attention.output.data(), D, S(1),
              gate_attended.weight_grad.data(), D);
      gemm<S>(Trans::No, Trans::No, rows, D, D, S(1), d_pre.data(), D, gate_attended.weight.data(), D, S(1),
              d_fused.data(), D);
    }
    // d_fused now holds dA per token (Plain + few keys: its direct part only; Plain + single
    // key: Σ_t dA in d_attended_sum already).
    if (single_key) {
      // A = V·W_oᵀ + b_o, V = g·W_vᵀ + b_v, one row per sequence.
      constexpr int offset = 2 * D * D;
      gemm<S>(Trans::Yes, Trans::No, D, D, batch, S(1), d_attended_sum.data(), D, ws.value.data(), D, S(1),
              attention.out_proj_weight_grad.data(), D);
      attention.out_proj_bias_grad += column_sums(d_attended_sum, 0, batch);
      ws.d_value.resize(batch, D);
      gemm<S>(Trans::No, Trans::No, batch, D, D, S(1), d_attended_sum.data(), D, attention.out_proj_weight.data(), D,
              S(0), ws.d_value.data(), D);
      gemm<S>(Trans::Yes, Trans::No, D, D, batch, S(1), ws.d_value.data(), D, goal.data(), D, S(1),
              attention.in_proj_weight_grad.data() + offset, D);
      Eigen::Map<RowVec<S, D>>(attention.in_proj_bias_grad.data() + 2 * D) += column_sums(ws.d_value, 0, batch);
      if (dgoal) {
        dgoal->resize(batch, D);
        gemm<S>(Trans::No, Trans::No, batch, D, D, S(1), ws.d_value.data(), D,
                attention.in_proj_weight.data() + offset, D, S(0), dgoal->data(), D);
      }
    } else if (few_keys) {
      few_keys_backward(tokens, goal, d_fused, report ? nullptr : &d_pre, ws, dtokens, dgoal);
    } else {
      attention.backward(tokens, goal, d_fused, ws.attention, dtokens ? &ws.d_query : nullptr, dgoal);
      if (dtokens) *dtokens += ws.d_query;
    }
  }

  using Slice = typename ParameterArena<S>::Slice;
  // A D × D linear map of the gate, as nn.Linear stores it (the bias maps are null without one).
  struct GateLinear {
    GateLinear(ParameterArena<S>& arena, const std::string& name, bool with_bias)
        : GateLinear{arena.take(name + ".weight", {DModel, DModel}),
                     with_bias ? arena.take(name + ".bias", {DModel}) : Slice{nullptr, nullptr}} {}
    Weight weight;
    Weight weight_grad;
    Bias bias;
    Bias bias_grad;

   private:
    GateLinear(Slice w, Slice b) : weight(w.value), weight_grad(w.grad), bias(b.value), bias_grad(b.grad) {}
  };

  mutable Attention attention;
  Norm norm;
  GateLinear gate_state;     // W_s, b_s (Plain: W_l, b_l)
  GateLinear gate_attended;  // W_ga, b_ga (Plain: W_v, no bias)

 private:
  static constexpr int head_dim = DModel / Heads;

  // Few keys, forward: K, V of the goal tokens, their head blocks k̃, ṽ, then per sequence
  // K̃ = k̃·W_q/√d_head, β = k̃·b_q/√d_head, Ũ = ṽ·W_oᵀ (and Ũ·W_vᵀ for Plain's gate), the scores
  // S = H_s·K̃ᵀ + β, P = softmax over each head's Lg keys, and A = P·Ũ + b_o.
  void few_keys_forward(const Rows<S, DModel>& tokens, const Rows<S, DModel>& goal, Workspace& ws) const {
    constexpr int D = DModel;
    const int batch = ws.batch, steps = ws.steps, lg = ws.goal_tokens, hl = Heads * lg, keys = batch * hl;
    const S inv_sqrt = S(1) / std::sqrt(S(head_dim));
    const S* w = attention.in_proj_weight.data();
    const S* bias = attention.in_proj_bias.data();
    auto& kv = ws.kv;
    kv.resize(goal.rows(), 2 * D);
    kv.rowwise() = Eigen::Map<const RowVec<S, 2 * D>>(bias + D);
    gemm<S>(Trans::No, Trans::Yes, int(goal.rows()), 2 * D, D, S(1), goal.data(), D, w + D * D, D, S(1), kv.data(),
            2 * D);
    ws.key_blocks.setZero(keys, D);
    ws.value_blocks.setZero(keys, D);
    for (int b = 0; b < batch; ++b)
      for (int h = 0; h < Heads; ++h)
        for (int j = 0; j < lg; ++j) {
          const int r = b * hl + h * lg + j, g = b * lg + j;
          ws.key_blocks.row(r).template segment<head_dim>(h * head_dim) =
              kv.row(g).template segment<head_dim>(h * head_dim);
          ws.value_blocks.row(r).template segment<head_dim>(h * head_dim) =
              kv.row(g).template segment<head_dim>(D + h * head_dim);
        }
    ws.query_keys.resize(keys, D);
    gemm<S>(Trans::No, Trans::No, keys, D, D, inv_sqrt, ws.key_blocks.data(), D, w, D, S(0), ws.query_keys.data(), D);
    ws.key_bias.resize(keys);
    const Eigen::Map<const RowVec<S, D>> b_q(bias);
    for (int r = 0; r < keys; ++r) ws.key_bias[r] = inv_sqrt * ws.key_blocks.row(r).dot(b_q);
    ws.output_values.resize(keys, D);
    gemm<S>(Trans::No, Trans::Yes, keys, D, D, S(1), ws.value_blocks.data(), D, attention.out_proj_weight.data(), D,
            S(0), ws.output_values.data(), D);
    if constexpr (!report) {
      ws.gate_values.resize(keys, D);
      gemm<S>(Trans::No, Trans::Yes, keys, D, D, S(1), ws.output_values.data(), D, gate_attended.weight.data(), D,
              S(0), ws.gate_values.data(), D);
    }
    const int rows = batch * steps;
    auto& probs = ws.probs;
    probs.resize(rows, hl);
    auto& attended = ws.attended_tokens;
    attended.resize(rows, D);
    attended.rowwise() = attention.out_proj_bias;
    for (int b = 0; b < batch; ++b) {
      S* p = probs.data() + std::ptrdiff_t(b) * steps * hl;
      gemm<S>(Trans::No, Trans::Yes, steps, hl, D, S(1), tokens.data() + std::ptrdiff_t(b) * steps * D, D,
              ws.query_keys.data() + std::ptrdiff_t(b) * hl * D, D, S(0), p, hl);
      const S* beta = ws.key_bias.data() + std::ptrdiff_t(b) * hl;
      for (int t = 0; t < steps; ++t)
        for (int h = 0; h < Heads; ++h) {
          S* row = p + std::ptrdiff_t(t) * hl + h * lg;
          const S* shift = beta + h * lg;
          S top = row[0] + shift[0];
          for (int j = 0; j < lg; ++j) top = std::max(top, row[j] += shift[j]);
          S sum = 0;
          for (int j = 0; j < lg; ++j) sum += row[j] = std::exp(row[j] - top);
          const S inv_sum = S(1) / sum;
          for (int j = 0; j < lg; ++j) row[j] *= inv_sum;
        }
      gemm<S>(Trans::No, Trans::No, steps, D, hl, S(1), p, hl, ws.output_values.data() + std::ptrdiff_t(b) * hl * D, D,
              S(1), attended.data() + std::ptrdiff_t(b) * steps * D, D);
    }
  }

  // Few keys, backward, from dA per token (d_attended) and, for Plain, the gate's dz (whose
  // W_v·A term went through Ũ·W_vᵀ); adds into *dtokens, writes *dgoal.
  void few_keys_backward(const Rows<S, DModel>& tokens, const Rows<S, DModel>& goal, const Rows<S, DModel>& d_attended,
                         const Rows<S, DModel>* d_pre_gate, Workspace& ws, Rows<S, DModel>* dtokens,
                         Rows<S, DModel>* dgoal) {
    constexpr int D = DModel;
    const int batch = ws.batch, steps = ws.steps, lg = ws.goal_tokens, hl = Heads * lg, keys = batch * hl;
    const int rows = batch * steps;
    const S inv_sqrt = S(1) / std::sqrt(S(head_dim));
    const auto& probs = ws.probs;
    auto& d_probs = ws.d_probs;
    d_probs.resize(rows, hl);
    ws.d_output_values.resize(keys, D);
    if (d_pre_gate) ws.d_gate_values.resize(keys, D);
    for (int b = 0; b < batch; ++b) {
      const std::ptrdiff_t t0 = std::ptrdiff_t(b) * steps, k0 = std::ptrdiff_t(b) * hl;
      const S* p = probs.data() + t0 * hl;
      S* dp = d_probs.data() + t0 * hl;
      // dP = dA·Ũᵀ (+ dz·(Ũ W_vᵀ)ᵀ), dŨ = Pᵀ·dA, d(Ũ W_vᵀ) = Pᵀ·dz.
      gemm<S>(Trans::No, Trans::Yes, steps, hl, D, S(1), d_attended.data() + t0 * D, D,
              ws.output_values.data() + k0 * D, D, S(0), dp, hl);
      gemm<S>(Trans::Yes, Trans::No, hl, D, steps, S(1), p, hl, d_attended.data() + t0 * D, D, S(0),
              ws.d_output_values.data() + k0 * D, D);
      if (d_pre_gate) {
        gemm<S>(Trans::No, Trans::Yes, steps, hl, D, S(1), d_pre_gate->data() + t0 * D, D,
                ws.gate_values.data() + k0 * D, D, S(1), dp, hl);
        gemm<S>(Trans::Yes, Trans::No, hl, D, steps, S(1), p, hl, d_pre_gate->data() + t0 * D, D, S(0),
                ws.d_gate_values.data() + k0 * D, D);
      }
    }
    attention.out_proj_bias_grad += column_sums(d_attended, 0, rows);
    if (d_pre_gate) {
      // Ũ W_vᵀ and W_v·b_o: dW_v += d(Ũ W_vᵀ)ᵀ·Ũ + (Σ dz)ᵀ b_o, dŨ += d(Ũ W_vᵀ)·W_v, db_o += (Σ dz)·W_v.
      gemm<S>(Trans::Yes, Trans::No, D, D, keys, S(1), ws.d_gate_values.data(), D, ws.output_values.data(), D, S(1),
              gate_attended.weight_grad.data(), D);
      const RowVec<S, D> dz_sum = column_sums(*d_pre_gate, 0, rows);
      const RowVec<S, D> b_o = attention.out_proj_bias;
      gemm<S>(Trans::Yes, Trans::No, D, D, 1, S(1), dz_sum.data(), D, b_o.data(), D, S(1),
              gate_attended.weight_grad.data(), D);
      gemm<S>(Trans::No, Trans::No, 1, D, D, S(1), dz_sum.data(), D, gate_attended.weight.data(), D, S(1),
              attention.out_proj_bias_grad.data(), D);
      gemm<S>(Trans::No, Trans::No, keys, D, D, S(1), ws.d_gate_values.data(), D, gate_attended.weight.data(), D, S(1),
              ws.d_output_values.data(), D);
    }
    // Ũ = ṽ·W_oᵀ: dW_o += dŨᵀ·ṽ, dṽ = dŨ·W_o (into d_blocks).
    gemm<S>(Trans::Yes, Trans::No, D, D, keys, S(1), ws.d_output_values.data(), D, ws.value_blocks.data(), D, S(1),
            attention.out_proj_weight_grad.data(), D);
    auto& d_blocks = ws.d_blocks;
    d_blocks.resize(keys, D);
    gemm<S>(Trans::No, Trans::No, keys, D, D, S(1), ws.d_output_values.data(), D, attention.out_proj_weight.data(), D,
            S(0), d_blocks.data(), D);
    auto& d_kv = ws.d_kv;
    d_kv.setZero(goal.rows(), 2 * D);
    scatter_blocks(d_blocks, batch, lg, D, d_kv);
    // Softmax over each head's keys: dS = P ⊙ (dP − Σ_j P dP); then the scores S = H_s·K̃ᵀ + β.
    for (Eigen::Index r = 0; r < rows; ++r)
      for (int h = 0; h < Heads; ++h) {
        const S* p = probs.data() + r * hl + h * lg;
        S* dp = d_probs.data() + r * hl + h * lg;
        S dot = 0;
        for (int j = 0; j < lg; ++j) dot += p[j] * dp[j];
        for (int j = 0; j < lg; ++j) dp[j] = p[j] * (dp[j] - dot);
      }
    ws.d_query_keys.resize(keys, D);
    ws.d_key_bias.setZero(keys);
    for (int b = 0; b < batch; ++b) {
      const std::ptrdiff_t t0 = std::ptrdiff_t(b) * steps, k0 = std::ptrdiff_t(b) * hl;
      const S* ds = d_probs.data() + t0 * hl;
      if (dtokens)
        gemm<S>(Trans::No, Trans::No, steps, D, hl, S(1), ds, hl, ws.query_keys.data() + k0 * D, D, S(1),
                dtokens->data() + t0 * D, D);
      gemm<S>(Trans::Yes, Trans::No, hl, D, steps, S(1), ds, hl, tokens.data() + t0 * D, D, S(0),
              ws.d_query_keys.data() + k0 * D, D);
      for (int t = 0; t < steps; ++t)
        for (int c = 0; c < hl; ++c) ws.d_key_bias[k0 + c] += ds[std::ptrdiff_t(t) * hl + c];
    }
    // K̃ = k̃·W_q/√d_head, β = k̃·b_q/√d_head: dW_q += k̃ᵀ·dK̃/√d_head, db_q += dβᵀ·k̃/√d_head,
    // dk̃ = (dK̃·W_qᵀ + dβ ⊗ b_q)/√d_head.
    S* w_grad = attention.in_proj_weight_grad.data();
    gemm<S>(Trans::Yes, Trans::No, D, D, keys, inv_sqrt, ws.key_blocks.data(), D, ws.d_query_keys.data(), D, S(1),
            w_grad, D);
    Eigen::Map<RowVec<S, D>> db_q(attention.in_proj_bias_grad.data());
    const Eigen::Map<const RowVec<S, D>> b_q(attention.in_proj_bias.data());
    for (int r = 0; r < keys; ++r) {
      const S scaled = inv_sqrt * ws.d_key_bias[r];
      db_q += scaled * ws.key_blocks.row(r);
      d_blocks.row(r) = scaled * b_q;
    }
    gemm<S>(Trans::No, Trans::Yes, keys, D, D, inv_sqrt, ws.d_query_keys.data(), D, attention.in_proj_weight.data(), D,
            S(1), d_blocks.data(), D);
    scatter_blocks(d_blocks, batch, lg, 0, d_kv);
    // [K | V] = g·[W_k; W_v]ᵀ + [b_k; b_v].
    const int goals = int(goal.rows());
    gemm<S>(Trans::Yes, Trans::No, 2 * D, D, goals, S(1), d_kv.data(), 2 * D, goal.data(), D, S(1), w_grad + D * D, D);
    RowVec<S, 2 * D> d_kv_sum = RowVec<S, 2 * D>::Zero();
    for (int g = 0; g < goals; ++g) d_kv_sum += d_kv.row(g);
    Eigen::Map<RowVec<S, 2 * D>>(attention.in_proj_bias_grad.data() + D) += d_kv_sum;
    if (dgoal) {
      dgoal->resize(goals, D);
      gemm<S>(Trans::No, Trans::No, goals, D, 2 * D, S(1), d_kv.data(), 2 * D, attention.in_proj_weight.data() + D * D,
              D, S(0), dgoal->data(), D);
    }
  }

  // Adds head h's block of row (b, h, j) of `blocks` into columns offset + h·d_head of goal row b·Lg + j.
  static void scatter_blocks(const Rows<S, DModel>& blocks, int batch, int lg, int offset, Rows<S, 2 * DModel>& out) {
    for (int b = 0; b < batch; ++b)
      for (int h = 0; h < Heads; ++h)
        for (int j = 0; j < lg; ++j)
          out.row(b * lg + j).template segment<head_dim>(offset + h * head_dim) +=
              blocks.row((b * Heads + h) * lg + j).template segment<head_dim>(h * head_dim);
  }

  // out: rows × D = x·Wᵀ + b for the D rows of W at `weight`.
  static void broadcast_projection(const Rows<S, DModel>& x, const S* weight, const S* bias, Rows<S, DModel>& out) {
    const auto rows = static_cast<int>(x.rows());
    out.resize(rows, DModel);
    out.rowwise() = Eigen::Map<const RowVec<S, DModel>>(bias);
    gemm<S>(Trans::No, Trans::Yes, rows, DModel, DModel, S(1), x.data(), DModel, weight, DModel, S(1), out.data(),
            DModel);
  }

  static void sum_over_steps(const Rows<S, DModel>& x, int batch, int steps, Rows<S, DModel>& sums) {
    sums.resize(batch, DModel);
    for (int b = 0; b < batch; ++b) sums.row(b) = column_sums(x, Eigen::Index(b) * steps, steps);
  }

  // Σ of rows [first, first + count): row by row (Eigen's colwise() on a row-major matrix
  // walks each column down the whole matrix, ~40× slower at (B·T) = 7680 rows).
  static RowVec<S, DModel> column_sums(const Rows<S, DModel>& x, Eigen::Index first, Eigen::Index count) {
    RowVec<S, DModel> sum = RowVec<S, DModel>::Zero();
    for (Eigen::Index r = first, end = first + count; r < end; ++r) sum += x.row(r);
    return sum;
  }

  static void sigmoid_in_place(Rows<S, DModel>& z) { z.array() = S(1) / (S(1) + (-z.array()).exp()); }

  mutable Dropout<S, DModel> dropout_;
  GatedFusionPath path_ = GatedFusionPath::Auto;
};

}  // namespace gcrl::nn
