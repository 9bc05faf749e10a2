// Multi-head attention, as torch.nn.MultiheadAttention(DModel, Heads, batch_first=True):
//   Q = query·W_qᵀ + b_q,  K = kv·W_kᵀ + b_k,  V = kv·W_vᵀ + b_v       (the in-projection)
//   head_h = softmax(Q_h K_hᵀ / √d_head + mask) V_h                     (eq. 23, per head)
//   y = concat(head_1 … head_H)·W_oᵀ + b_o                             (the out-projection)
// The tensors carry torch's state_dict names, so a PyTorch MultiheadAttention's weights
// load directly: "<name>.in_proj_weight" [3D × D] (W_q; W_k; W_v stacked), "<name>.in_proj_bias"
// [3D], "<name>.out_proj.weight" [D × D], "<name>.out_proj.bias" [D].
//
// Use:
//   MultiHeadAttention<float, 128, 4> attn(arena, "attn");       // dropout 0, as torch's default
//   MultiHeadAttention<float, 128, 4>::Workspace ws;              // one per call site, reused
//   // self-attention over `batch` sequences of T tokens, x: (batch·T) × D, row b·T + t:
//   const auto& y = attn.forward(x, batch, AttentionMask{.causal = true}, ws);
//   attn.backward(x, dy, ws, &dx);                                // dx overwritten; grads accumulate
//   // cross-attention, queries (batch·Tq) × D from one source, keys = values (batch·Tk) × D
//   // from another (a decoder's memory; gated fusion's goal tokens):
//   const auto& z = attn.forward(queries, memory, batch, AttentionMask{.key_padding = pad}, ws);
//   attn.backward(queries, memory, dz, ws, &dqueries, &dmemory);
// The backward takes the same inputs as the forward (it does not keep pointers to them), and
// the mask's arrays must stay alive until it (the workspace keeps a view of the mask).
//
// Masks: attention_mask.hpp (none, causal, key padding per sequence as bytes or lengths, an
// arbitrary boolean Tq × Tk mask, combinable). A query whose keys are all hidden has zero
// attention weights: its attention output is zero (so y's row is out_proj.bias) and no
// gradient flows through it — a defined value where PyTorch returns NaN.
//
// Algorithms (attention_kernels.hpp): Direct for short sequences (stores the tq × tk weights),
// Flash for long ones (online softmax, memory linear in T); Auto picks by size, and
// set_algorithm forces one (both are exact and agree).
//
// Dropout on the attention weights (torch's `dropout` argument, which nn.Transformer sets to
// its dropout) is applied in training mode only; the layer owns its random stream (pass each
// layer its own, e.g. rng.split()) and draws one seed per forward, so the backward
// regenerates the same mask; rng() exposes the stream for checkpoints and replays.
//
// Steady state allocates nothing: the workspace's buffers are sized by the first forward of
// a batch shape and reused while it repeats (and never shrink).
#pragma once

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "gcrl/core/aligned_allocator.hpp"
#include "gcrl/core/error.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/attention_kernels.hpp"
#include "gcrl/nn/attention_mask.hpp"
#include "gcrl/nn/gemm.hpp"

namespace gcrl::nn {

// The projections' tensor names: nn.MultiheadAttention's by default; gpt() gives those of a
// GPT block's fused Linear layers (qkv = [W_q; W_k; W_v] stacked as in_proj, proj = out_proj).
struct AttentionNames {
  const char* in_weight = "in_proj_weight";
  const char* in_bias = "in_proj_bias";
  const char* out_weight = "out_proj.weight";
  const char* out_bias = "out_proj.bias";
  static constexpr AttentionNames gpt() { return {"qkv.weight", "qkv.bias", "proj.weight", "proj.bias"}; }
};

template <class S, int DModel, int Heads>
class MultiHeadAttention {
  static_assert(Heads >= 1 && DModel % Heads == 0, "d_model must be a multiple of the number of heads");

 public:
  static constexpr int d_model = DModel;
  static constexpr int heads = Heads;
  static constexpr int head_dim = DModel / Heads;
  static constexpr std::size_t arena_size =
      ParameterArena<S>::footprint(std::size_t(3) * DModel * DModel) + ParameterArena<S>::footprint(3 * DModel) +
      ParameterArena<S>::footprint(std::size_t(DModel) * DModel) + ParameterArena<S>::footprint(DModel);

  using InWeight = Eigen::Map<Fixed<S, 3 * DModel, DModel>, Eigen::Aligned64>;
  using InBias = Eigen::Map<RowVec<S, 3 * DModel>, Eigen::Aligned64>;
  using OutWeight = Eigen::Map<Fixed<S, DModel, DModel>, Eigen::Aligned64>;
  using OutBias = Eigen::Map<RowVec<S, DModel>, Eigen::Aligned64>;

  // Everything one call site needs between its forward and its backward.
  struct Workspace {
    Rows<S, 3 * DModel> qkv;     // self-attention: [Q | K | V] of every token
    Rows<S, DModel> q;           // cross-attention: Q of every query token
    Rows<S, 2 * DModel> kv;      // cross-attention: [K | V] of every key token
    Rows<S, DModel> context;     // the heads' outputs side by side, before out_proj
    Rows<S, DModel> output;      // y
    Rows<S, DModel> d_context;   // backward: dLoss/dcontext
    Rows<S, 3 * DModel> d_qkv;   // backward, self-attention
    Rows<S, DModel> d_q;         // backward, cross-attention
    Rows<S, 2 * DModel> d_kv;
    std::vector<S, AlignedAllocator<S>> saved;    // the weights (Direct) or row log-sum-exps (Flash)
    std::vector<S, AlignedAllocator<S>> scratch;  // per-thread kernel tiles
    // What the forward saw, for the backward.
    attention::Problem<S> problem{};
    AttentionAlgorithm algorithm = AttentionAlgorithm::Auto;
    bool self = true;

    // Floats held by the attention kernels (weights or statistics, plus tiles): what the
    // Direct path spends quadratically and Flash linearly in T.
    std::size_t kernel_floats() const { return saved.size() + scratch.size(); }
  };

  MultiHeadAttention(ParameterArena<S>& arena, const std::string& name, double dropout = 0.0, Rng rng = Rng(0))
      : MultiHeadAttention{arena, name, AttentionNames{}, dropout, rng} {}

  // The same tensors under other names (AttentionNames::gpt(): a GPT block's "qkv" and "proj").
  MultiHeadAttention(ParameterArena<S>& arena, const std::string& name, const AttentionNames& names,
                     double dropout = 0.0, Rng rng = Rng(0))
      : MultiHeadAttention{arena.take(name + "." + names.in_weight, {3 * DModel, DModel}),
                           arena.take(name + "." + names.in_bias, {3 * DModel}),
                           arena.take(name + "." + names.out_weight, {DModel, DModel}),
                           arena.take(name + "." + names.out_bias, {DModel}), dropout, rng} {}

  // PyTorch's initialisation: in_proj_weight Xavier-uniform over (fan_in D, fan_out 3D),
  // out_proj.weight uniform in ±1/√D (nn.Linear's), both biases zero.
  void init_default(Rng& rng) {
    const double in_bound = std::sqrt(6.0 / (DModel + 3.0 * DModel));
    for (int i = 0; i < in_proj_weight.size(); ++i) in_proj_weight.data()[i] = S(rng.uniform(-in_bound, in_bound));
    const double out_bound = 1.0 / std::sqrt(double(DModel));
    for (int i = 0; i < out_proj_weight.size(); ++i) out_proj_weight.data()[i] = S(rng.uniform(-out_bound, out_bound));
    in_proj_bias.setZero();
    out_proj_bias.setZero();
  }

  void set_training(bool training) { training_ = training; }
  bool training() const { return training_; }
  void set_algorithm(AttentionAlgorithm algorithm) { algorithm_ = algorithm; }
  // Flash tile sizes (queries × keys); the defaults suit the gemm, tests shrink them.
  void set_flash_tiles(int query_tile, int key_tile) {
    assert(query_tile >= 1 && key_tile >= 1);
    query_tile_ = query_tile;
    key_tile_ = key_tile;
  }
  AttentionAlgorithm algorithm() const { return algorithm_; }
  double dropout() const { return dropout_; }
  Rng& rng() { return rng_; }

  // Self-attention over `batch` sequences of T = x.rows() / batch tokens.
  // x: (batch·T) × D  →  ws.output: (batch·T) × D
  const Rows<S, DModel>& forward(const Rows<S, DModel>& x, int batch, const AttentionMask& mask, Workspace& ws) {
    const int length = sequence_length(x, batch);
    ws.self = true;
    project(x, in_proj_weight.data(), in_proj_bias.data(), ws.qkv);
    attend(batch, length, length, ws.qkv.data(), 3 * DModel, ws.qkv.data() + DModel, ws.qkv.data() + 2 * DModel,
           3 * DModel, mask, ws);
    return ws.output;
  }

  // Cross-attention: queries (batch·Tq) × D, keys = values (batch·Tk) × D  →  ws.output: (batch·Tq) × D
  const Rows<S, DModel>& forward(const Rows<S, DModel>& query, const Rows<S, DModel>& key_value, int batch,
                                 const AttentionMask& mask, Workspace& ws) {
    const int tq = sequence_length(query, batch), tk = sequence_length(key_value, batch);
    ws.self = false;
    project(query, in_proj_weight.data(), in_proj_bias.data(), ws.q);
    project(key_value, in_proj_weight.data() + DModel * DModel, in_proj_bias.data() + DModel, ws.kv);
    attend(batch, tq, tk, ws.q.data(), DModel, ws.kv.data(), ws.kv.data() + DModel, 2 * DModel, mask, ws);
    return ws.output;
  }

  // After forward(x, batch, mask, ws). dy: (batch·T) × D  →  dx (skipped when null, overwritten);
  // accumulates every parameter gradient.
  void backward(const Rows<S, DModel>& x, const Rows<S, DModel>& dy, Workspace& ws, Rows<S, DModel>* dx) {
    assert(ws.self && dy.rows() == x.rows());
    ws.d_qkv.resize(x.rows(), 3 * DModel);
    attend_backward(dy, ws, ws.d_qkv.data(), 3 * DModel, ws.d_qkv.data() + DModel, ws.d_qkv.data() + 2 * DModel,
                    3 * DModel);
    project_backward(x, ws.d_qkv, in_proj_weight.data(), in_proj_weight_grad.data(), in_proj_bias_grad.data(), dx);
  }

  // After forward(query, key_value, batch, mask, ws). dy: (batch·Tq) × D  →  dquery, dkey_value
  // (each skipped when null, overwritten); accumulates every parameter gradient.
  void backward(const Rows<S, DModel>& query, const Rows<S, DModel>& key_value, const Rows<S, DModel>& dy,
                Workspace& ws, Rows<S, DModel>* dquery, Rows<S, DModel>* dkey_value) {
    assert(!ws.self && dy.rows() == query.rows());
    ws.d_q.resize(query.rows(), DModel);
    ws.d_kv.resize(key_value.rows(), 2 * DModel);
    attend_backward(dy, ws, ws.d_q.data(), DModel, ws.d_kv.data(), ws.d_kv.data() + DModel, 2 * DModel);
    project_backward(query, ws.d_q, in_proj_weight.data(), in_proj_weight_grad.data(), in_proj_bias_grad.data(),
                     dquery);
    project_backward(key_value, ws.d_kv, in_proj_weight.data() + DModel * DModel,
                     in_proj_weight_grad.data() + DModel * DModel, in_proj_bias_grad.data() + DModel, dkey_value);
  }

  InWeight in_proj_weight;
  InWeight in_proj_weight_grad;
  InBias in_proj_bias;
  InBias in_proj_bias_grad;
  OutWeight out_proj_weight;
  OutWeight out_proj_weight_grad;
  OutBias out_proj_bias;
  OutBias out_proj_bias_grad;

 private:
  using Slice = typename ParameterArena<S>::Slice;
  MultiHeadAttention(Slice in_w, Slice in_b, Slice out_w, Slice out_b, double dropout, Rng rng)
      : in_proj_weight(in_w.value), in_proj_weight_grad(in_w.grad), in_proj_bias(in_b.value),
        in_proj_bias_grad(in_b.grad), out_proj_weight(out_w.value), out_proj_weight_grad(out_w.grad),
        out_proj_bias(out_b.value), out_proj_bias_grad(out_b.grad), dropout_(dropout), rng_(rng) {
    assert(dropout >= 0.0 && dropout < 1.0);
  }

  static int sequence_length(const Rows<S, DModel>& x, int batch) {
    if (batch < 1 || x.rows() == 0 || x.rows() % batch != 0)
      throw Error("attention: " + std::to_string(x.rows()) + " rows are not " + std::to_string(batch) +
                  " sequences of equal length");
    return static_cast<int>(x.rows() / batch);
  }

  template <class V>
  static void grow(V& buffer, std::size_t size) {
    if (buffer.size() < size) buffer.resize(size);
  }

  // out = x·Wᵀ + b for the Out = out.cols() rows of W at `weight`. In blocks of rows, so the
  // bias rows written first are still in cache when the product adds to them.
  template <int Out>
  static void project(const Rows<S, DModel>& x, const S* weight, const S* bias, Rows<S, Out>& out) {
    const auto rows = static_cast<int>(x.rows());
    out.resize(rows, Out);
    const Eigen::Map<const RowVec<S, Out>> b(bias);
    constexpr int block = std::max(6, (32768 / Out) / 6 * 6);  // ~128 KiB of output per block
    for (int r0 = 0; r0 < rows; r0 += block) {
      const int count = std::min(block, rows - r0);
      for (int r = r0; r < r0 + count; ++r) out.row(r) = b;
      gemm<S>(Trans::No, Trans::Yes, count, Out, DModel, S(1), x.data() + std::ptrdiff_t(r0) * DModel, DModel, weight,
              DModel, S(1), out.data() + std::ptrdiff_t(r0) * Out, Out);
    }
  }

  // dW += dyᵀ·x, db += Σ dy, dx = dy·W (dx skipped when null) for the Out rows of W at `weight`.
  template <int Out>
  static void project_backward(const Rows<S, DModel>& x, const Rows<S, Out>& dy, const S* weight, S* weight_grad,
                               S* bias_grad, Rows<S, DModel>* dx) {
    const auto rows = static_cast<int>(x.rows());
    gemm<S>(Trans::Yes, Trans::No, Out, DModel, rows, S(1), dy.data(), Out, x.data(), DModel, S(1), weight_grad,
            DModel);
    Eigen::Map<RowVec<S, Out>> db(bias_grad);
    for (int r = 0; r < rows; ++r) db += dy.row(r);
    if (dx) {
      dx->resize(rows, DModel);
      gemm<S>(Trans::No, Trans::No, rows, DModel, Out, S(1), dy.data(), Out, weight, DModel, S(0), dx->data(),
              DModel);
    }
  }

  void attend(int batch, int tq, int tk, const S* q, int ldq, const S* k, const S* v, int ldkv,
              const AttentionMask& mask, Workspace& ws) {
    if (!mask.fits(batch, tq, tk))
      throw Error("attention: the mask does not fit " + std::to_string(batch) + " sequences of " + std::to_string(tq) +
                  " queries and " + std::to_string(tk) + " keys (key padding needs batch × Tk bytes, key lengths "
                  "batch values, the boolean mask Tq × Tk bytes)");
    auto& problem = ws.problem;
    problem.batch = batch;
    problem.heads = Heads;
    problem.head_dim = head_dim;
    problem.tq = tq;
    problem.tk = tk;
    problem.q = q;
    problem.ldq = ldq;
    problem.k = k;
    problem.ldk = ldkv;
    problem.v = v;
    problem.ldv = ldkv;
    problem.mask = mask;
    problem.query_tile = query_tile_;
    problem.key_tile = key_tile_;
    const bool drop = training_ && dropout_ > 0.0;
    problem.dropout = drop ? dropout_ : 0.0;
    problem.dropout_seed = drop ? rng_() : 0;
    ws.algorithm = attention::resolve(algorithm_, problem);
    grow(ws.saved, attention::saved_size(problem, ws.algorithm));
    const std::size_t parts = std::size_t(attention::parts_for(problem.items()));
    grow(ws.scratch, parts * std::max(attention::forward_scratch(problem, ws.algorithm),
                                      attention::backward_scratch(problem, ws.algorithm)));
    ws.context.resize(std::ptrdiff_t(batch) * tq, DModel);
    attention::forward(problem, ws.algorithm, ws.context.data(), DModel, ws.saved.data(), ws.scratch.data());
    project(ws.context, out_proj_weight.data(), out_proj_bias.data(), ws.output);
  }

  void attend_backward(const Rows<S, DModel>& dy, Workspace& ws, S* dq, int lddq, S* dk, S* dv, int lddkv) {
    assert(dy.rows() == ws.context.rows());
    project_backward(ws.context, dy, out_proj_weight.data(), out_proj_weight_grad.data(), out_proj_bias_grad.data(),
                     &ws.d_context);
    const std::size_t parts = std::size_t(attention::parts_for(ws.problem.items()));
    grow(ws.scratch, parts * attention::backward_scratch(ws.problem, ws.algorithm));
    attention::backward(ws.problem, ws.algorithm, ws.context.data(), DModel, ws.saved.data(), ws.d_context.data(),
                        DModel, dq, lddq, dk, lddkv, dv, lddkv, ws.scratch.data());
  }

  double dropout_;
  Rng rng_;
  bool training_ = true;
  AttentionAlgorithm algorithm_ = AttentionAlgorithm::Auto;
  int query_tile_ = attention::flash_query_tile;
  int key_tile_ = attention::flash_key_tile;
};

}  // namespace gcrl::nn
