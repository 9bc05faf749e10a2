// CellEncoder: the report's state encoder z = enc(s) for a board of Cells one-hot cells
// (SPEC.md Arc 3; reference §4.2, M:gcrl_intrinsic/streaming.ipynb). An MLP
// Cells → 128 → ReLU → 128→64 → ReLU → 64→Latent maps the one-hot board to a latent z, and it
// is trained self-supervised as a classifier against an embedding table E (Cells × Latent):
// logits = z·Eᵀ, cross-entropy to the cell's index. Tensors: "encoder.{0,2,4}.{weight,bias}",
// "embedding.weight".
#pragma once

#include <span>
#include <string>

#include "gcrl/core/categorical.hpp"
#include "gcrl/core/parameter_arena.hpp"
#include "gcrl/core/random.hpp"
#include "gcrl/core/tensor.hpp"
#include "gcrl/nn/losses.hpp"
#include "gcrl/nn/mlp.hpp"

namespace gcrl::nn {

template <class S, int Cells, int Latent = 64, int Hidden = 128>
class CellEncoder {
 public:
  using Scalar = S;
  static constexpr int num_cells = Cells;
  static constexpr int latent_dim = Latent;
  using Net = Mlp<S, ReLU, Cells, Hidden, 64, Latent>;
  using Table = Eigen::Map<Fixed<S, Cells, Latent>, Eigen::Aligned64>;
  static constexpr std::size_t arena_size = Net::arena_size + ParameterArena<S>::footprint(std::size_t(Cells) * Latent);

  // PyTorch's defaults: Linear uniform ±1/√in, Embedding standard normal.
  explicit CellEncoder(Rng& rng) : CellEncoder(rng, arena_size) {}

  ParameterArena<S>& parameters() { return arena_; }
  const ParameterArena<S>& parameters() const { return arena_; }

  // boards: B × Cells (one-hot), cells: B indices  →  mean cross-entropy; accumulates gradients.
  double accumulate_gradients(const Rows<S, Cells>& boards, std::span<const int> cells) {
    const auto& z = net_.forward(boards, ws_);
    logits_.noalias() = z * table_.transpose();
    const double loss = double(softmax_cross_entropy<S, Cells>(logits_, cells, dlogits_));
    table_grad_.noalias() += dlogits_.transpose() * z;
    ws_.output_gradient().noalias() = dlogits_ * table_;
    net_.backward(boards, ws_, nullptr);
    return loss;
  }

  // z = enc(board)
  Vec<double, Latent> encode(const Vec<double, Cells>& board) const {
    single_ = board.transpose().template cast<S>();
    return net_.forward(single_, single_ws_).row(0).transpose().template cast<double>();
  }
  // The cell the classifier reads back from the board.
  int classify(const Vec<double, Cells>& board) const {
    const Vec<double, Latent> z = encode(board);
    const Eigen::Matrix<double, 1, Cells> logits = z.transpose() * table_.template cast<double>().transpose();
    return argmax(logits);
  }

 private:
  CellEncoder(Rng& rng, std::size_t capacity)
      : arena_(capacity), net_(arena_, "encoder"),
        table_slice_(arena_.take("embedding.weight", {Cells, Latent})), table_(table_slice_.value),
        table_grad_(table_slice_.grad) {
    net_.init_default(rng);
    for (int i = 0; i < table_.size(); ++i) table_.data()[i] = S(rng.normal());
  }

  ParameterArena<S> arena_;
  Net net_;
  typename ParameterArena<S>::Slice table_slice_;
  Table table_;
  Table table_grad_;
  typename Net::Workspace ws_;
  Rows<S, Cells> logits_, dlogits_;
  mutable Rows<S, Cells> single_;
  mutable typename Net::Workspace single_ws_;
};

}  // namespace gcrl::nn
