// Eigen aliases for activations and parameters.
// Activations are row-major `Rows<S, D>`: one row per sample (or token), D features
// known at compile time, the number of rows chosen at run time.
#pragma once

#include <Eigen/Core>

namespace gcrl {

// Eigen refuses a row-major matrix with a single column, so D == 1 falls back to
// column-major (the memory layout of a column vector is the same either way).
template <class S, int D>
using Rows = Eigen::Matrix<S, Eigen::Dynamic, D, D == 1 ? Eigen::ColMajor : Eigen::RowMajor>;

// A fixed-size row-major matrix (a weight of shape Out x In, as PyTorch stores it).
template <class S, int R, int C>
using Fixed = Eigen::Matrix<S, R, C, (C == 1 && R != 1) ? Eigen::ColMajor : Eigen::RowMajor>;

template <class S, int N>
using RowVec = Eigen::Matrix<S, 1, N, Eigen::RowMajor>;

template <class S, int N>
using Vec = Eigen::Matrix<S, N, 1>;

}  // namespace gcrl
