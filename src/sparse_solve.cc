// SPDX-License-Identifier: Apache-2.0
#include "mlid/sparse_solve.h"

#include <cholmod.h>

#include <algorithm>

#include "dynamic_library.h"

namespace mlid {
namespace {

// CHOLMOD (with METIS, LAPACK, BLAS and OpenMP) is opened the first time a sparse step is
// taken, not at start-up (src/dynamic_library.h).
struct CholmodApi {
  decltype(&::cholmod_allocate_dense) allocate_dense;
  decltype(&::cholmod_allocate_sparse) allocate_sparse;
  decltype(&::cholmod_analyze) analyze;
  decltype(&::cholmod_factorize) factorize;
  decltype(&::cholmod_finish) finish;
  decltype(&::cholmod_free_dense) free_dense;
  decltype(&::cholmod_free_factor) free_factor;
  decltype(&::cholmod_free_sparse) free_sparse;
  decltype(&::cholmod_rcond) rcond;
  decltype(&::cholmod_solve) solve;
  decltype(&::cholmod_start) start;
};

const CholmodApi& Cholmod() {
  static const CholmodApi api = [] {
    const internal::DynamicLibrary library =
        internal::DynamicLibrary::Open({MLID_CHOLMOD_LIBRARY}, "for sparse Cholesky steps");
    CholmodApi a;
    library.Bind(&a.allocate_dense, "cholmod_allocate_dense");
    library.Bind(&a.allocate_sparse, "cholmod_allocate_sparse");
    library.Bind(&a.analyze, "cholmod_analyze");
    library.Bind(&a.factorize, "cholmod_factorize");
    library.Bind(&a.finish, "cholmod_finish");
    library.Bind(&a.free_dense, "cholmod_free_dense");
    library.Bind(&a.free_factor, "cholmod_free_factor");
    library.Bind(&a.free_sparse, "cholmod_free_sparse");
    library.Bind(&a.rcond, "cholmod_rcond");
    library.Bind(&a.solve, "cholmod_solve");
    library.Bind(&a.start, "cholmod_start");
    return a;
  }();
  return api;
}

// The lower triangle of m in CHOLMOD's compressed-column form, exact zeros left out
// (null when the allocation fails).
cholmod_sparse* LowerTriangle(const Eigen::MatrixXd& m, cholmod_common* common) {
  const int n = static_cast<int>(m.rows());
  long nonzeros = 0;
  for (int j = 0; j < n; ++j) {
    for (int i = j; i < n; ++i) nonzeros += m(i, j) != 0.0;
  }
  cholmod_sparse* a = Cholmod().allocate_sparse(n, n, nonzeros, 1, 1, -1, CHOLMOD_REAL, common);
  if (a == nullptr) return nullptr;
  int* column = static_cast<int*>(a->p);
  int* row = static_cast<int*>(a->i);
  double* value = static_cast<double*>(a->x);
  long k = 0;
  for (int j = 0; j < n; ++j) {
    column[j] = static_cast<int>(k);
    for (int i = j; i < n; ++i) {
      if (m(i, j) != 0.0) {
        row[k] = i;
        value[k] = m(i, j);
        ++k;
      }
    }
  }
  column[n] = static_cast<int>(k);
  return a;
}

}  // namespace

bool SparseInformationInverse(const Eigen::MatrixXd& information, double relative_threshold,
                              InformationInverse* out, std::string* message) {
  const int n = static_cast<int>(information.rows());
  auto fail = [&](const std::string& why) {
    if (message) *message = "sparse covariance: " + why;
    return false;
  };
  if (information.cols() != n || n == 0) return fail("not a square, non-empty matrix");
  if (!information.allFinite()) return fail("the information matrix is not finite");
  const Eigen::VectorXd d = information.diagonal();
  if (!(d.array() > 0.0).all()) return fail("a diagonal element is not positive");
  const Eigen::VectorXd scale = d.cwiseSqrt().cwiseInverse();
  const Eigen::MatrixXd scaled = scale.asDiagonal() * information * scale.asDiagonal();
  cholmod_common common;
  Cholmod().start(&common);
  common.print = 0;
  common.error_handler = nullptr;
  common.supernodal = CHOLMOD_SUPERNODAL;  // LLᵀ: an indefinite matrix is detected
  cholmod_sparse* a = LowerTriangle(scaled, &common);
  cholmod_factor* factor = a ? Cholmod().analyze(a, &common) : nullptr;
  bool ok = factor != nullptr && Cholmod().factorize(a, factor, &common) &&
            common.status == CHOLMOD_OK && factor->minor == static_cast<size_t>(n);
  std::string why = ok ? "" : "the scaled information matrix is not positive definite";
  // M̃⁻¹ by blocks of columns of the identity.
  Eigen::MatrixXd inverse(n, n);
  const int block = 256;
  for (int first = 0; ok && first < n; first += block) {
    const int width = std::min(block, n - first);
    cholmod_dense* rhs = Cholmod().allocate_dense(n, width, n, CHOLMOD_REAL, &common);
    ok = rhs != nullptr;
    if (ok) {
      Eigen::Map<Eigen::MatrixXd> r(static_cast<double*>(rhs->x), n, width);
      r.setZero();
      for (int c = 0; c < width; ++c) r(first + c, c) = 1.0;
      cholmod_dense* x = Cholmod().solve(CHOLMOD_A, factor, rhs, &common);
      ok = x != nullptr;
      if (ok) {
        inverse.middleCols(first, width) =
            Eigen::Map<const Eigen::MatrixXd>(static_cast<const double*>(x->x), n, width);
        Cholmod().free_dense(&x, &common);
      }
      Cholmod().free_dense(&rhs, &common);
    }
    if (!ok) why = "the solve for the columns of the inverse failed";
  }
  if (factor) Cholmod().free_factor(&factor, &common);
  if (a) Cholmod().free_sparse(&a, &common);
  Cholmod().finish(&common);
  if (!ok) return fail(why);
  if (!inverse.allFinite()) return fail("the inverse is not finite");
  // λ_min / λ_max ≥ 1 / (n tr M̃⁻¹): when that is at least the rank threshold, the dense
  // path would keep every eigenvalue.
  const double trace = inverse.trace();
  if (!(1.0 / (n * trace) >= relative_threshold)) {
    return fail(
        "the condition bound 1/(n tr M^-1) is below the rank threshold; the rank is "
        "decided by the dense inverse");
  }
  out->covariance =
      scale.asDiagonal() * (0.5 * (inverse + inverse.transpose())) * scale.asDiagonal();
  out->rank = n;
  out->dropped_directions.clear();
  out->scaled_eigenvalues.resize(0);
  out->ok = true;
  out->message.clear();
  return true;
}

bool SparseCholeskySolve(const Eigen::MatrixXd& m, const Eigen::VectorXd& b,
                         double min_reciprocal_condition, Eigen::VectorXd* x,
                         std::string* message) {
  const int n = static_cast<int>(m.rows());
  if (m.cols() != n || b.size() != n) {
    if (message) *message = "sparse solve: size mismatch";
    return false;
  }
  cholmod_common common;
  Cholmod().start(&common);
  common.print = 0;
  common.error_handler = nullptr;
  // Supernodal factorisations are always LLᵀ, so an indefinite matrix is detected
  // (a simplicial LDLᵀ would factor it).
  common.supernodal = CHOLMOD_SUPERNODAL;
  cholmod_sparse* a = LowerTriangle(m, &common);
  bool ok = a != nullptr;
  cholmod_factor* factor = nullptr;
  cholmod_dense* rhs = nullptr;
  cholmod_dense* solution = nullptr;
  if (ok) {
    factor = Cholmod().analyze(a, &common);
    ok = factor != nullptr && Cholmod().factorize(a, factor, &common) &&
         common.status == CHOLMOD_OK && factor->minor == static_cast<size_t>(n);
    if (!ok && message) *message = "sparse Cholesky: matrix not positive definite";
  }
  if (ok) {
    const double rcond = Cholmod().rcond(factor, &common);
    if (!(rcond * rcond >= min_reciprocal_condition)) {
      ok = false;
      if (message) *message = "sparse Cholesky: matrix too ill-conditioned for a plain solve";
    }
  }
  if (ok) {
    rhs = Cholmod().allocate_dense(n, 1, n, CHOLMOD_REAL, &common);
    ok = rhs != nullptr;
    if (ok) {
      double* r = static_cast<double*>(rhs->x);
      for (int i = 0; i < n; ++i) r[i] = b[i];
      solution = Cholmod().solve(CHOLMOD_A, factor, rhs, &common);
      ok = solution != nullptr;
    }
    if (ok) {
      const double* s = static_cast<const double*>(solution->x);
      x->resize(n);
      for (int i = 0; i < n; ++i) (*x)[i] = s[i];
      ok = x->allFinite();
    }
    if (!ok && message) *message = "sparse Cholesky: solve failed";
  }
  if (solution) Cholmod().free_dense(&solution, &common);
  if (rhs) Cholmod().free_dense(&rhs, &common);
  if (factor) Cholmod().free_factor(&factor, &common);
  if (a) Cholmod().free_sparse(&a, &common);
  Cholmod().finish(&common);
  return ok;
}

}  // namespace mlid
