// SPDX-License-Identifier: Apache-2.0
#ifndef MLID_SPARSE_SOLVE_H_
#define MLID_SPARSE_SOLVE_H_

#include <Eigen/Core>
#include <string>

#include "mlid/statistics.h"

namespace mlid {

/// Solves M x = b for a symmetric positive definite M by sparse Cholesky (CHOLMOD,
/// SuiteSparse; Chen, Davis, Hager & Rajamanickam 2008). Exact zeros of M are
/// structural zeros: the information matrix of many segments that share the
/// parameters but each carry their own initial states (or, later, instrument biases)
/// is an arrow — dense in the shared rows, block-diagonal elsewhere — and factors in
/// far less than the O(n³) of a dense eigen-decomposition.
///
/// Returns false (with *message) when M is not positive definite or when CHOLMOD's
/// estimate of the reciprocal condition number of the factor, min(diag L)/max(diag L)
/// squared, falls below `min_reciprocal_condition`; the caller then uses the
/// rank-truncating dense path (statistics.h, InvertInformation).
bool SparseCholeskySolve(const Eigen::MatrixXd& m, const Eigen::VectorXd& b,
                         double min_reciprocal_condition, Eigen::VectorXd* x, std::string* message);

/// The Cramér-Rao covariance M⁻¹ of an information matrix M from its sparse Cholesky
/// factorisation (CHOLMOD, as the sparse step), for the arrow-shaped M of many segments
/// with their own initial states and biases: in the scaled space of InvertInformation,
/// M̃ = D^-½ M D^-½ (D = diag M) is factored once, M̃⁻¹ is solved for column block by column
/// block (O(n · nnz L) instead of the O(n³) of a dense eigen-decomposition), and
/// M⁻¹ = D^-½ M̃⁻¹ D^-½.
///
/// The result is InvertInformation's (rank n, no dropped direction, scaled_eigenvalues
/// empty) to round-off, and it is taken only when that is certain: M̃ has a unit diagonal,
/// so λ_max ≤ tr M̃ = n and λ_min ≥ 1 / tr M̃⁻¹, and the bound 1 / (n tr M̃⁻¹) must be at
/// least `relative_threshold` (InvertInformation's rank threshold: then it keeps every
/// eigenvalue). Returns false (with *message) otherwise, and when a diagonal element is
/// not positive, M̃ is not positive definite or not finite; the caller then inverts
/// densely, with the rank decision.
bool SparseInformationInverse(const Eigen::MatrixXd& information, double relative_threshold,
                              InformationInverse* out, std::string* message);

}  // namespace mlid

#endif  // MLID_SPARSE_SOLVE_H_
