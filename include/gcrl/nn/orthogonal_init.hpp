// Orthogonal initialisation (Saxe et al. 2014), as torch.nn.init.orthogonal_: the weight
// (Out × In) becomes gain · Q, with Q the orthonormal factor of a standard-normal matrix's QR
// decomposition (signs fixed by R's diagonal, so Q is uniform over orthogonal matrices), taken
// on the transpose when Out < In so that the rows, not the columns, are orthonormal. The bias
// is set to a constant (PPO's implementations use 0).
#pragma once

#include <Eigen/QR>

#include "gcrl/core/random.hpp"
#include "gcrl/nn/linear.hpp"

namespace gcrl::nn {

template <class S, int In, int Out>
void orthogonal_init(Linear<S, In, Out>& layer, double gain, Rng& rng, double bias = 0.0) {
  constexpr int tall = Out > In ? Out : In;
  constexpr int wide = Out > In ? In : Out;
  Eigen::MatrixXd gaussian(tall, wide);
  for (int c = 0; c < wide; ++c)
    for (int r = 0; r < tall; ++r) gaussian(r, c) = rng.normal();
  Eigen::HouseholderQR<Eigen::MatrixXd> qr(gaussian);
  Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(tall, wide);
  const Eigen::MatrixXd r = qr.matrixQR();
  for (int c = 0; c < wide; ++c)
    if (r(c, c) < 0) q.col(c) = -q.col(c);
  for (int o = 0; o < Out; ++o)
    for (int i = 0; i < In; ++i) layer.weight(o, i) = S(gain * (Out > In ? q(o, i) : q(i, o)));
  layer.bias.setConstant(S(bias));
}

}  // namespace gcrl::nn
