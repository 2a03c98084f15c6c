// SPDX-License-Identifier: Apache-2.0
// The buffet candidate of mlid gap (docs/gap.md, "Buffet"): a Whittle likelihood on the
// residual periodograms of short windows of one accelerometer channel. Internal.
#ifndef MLID_SRC_GAP_BUFFET_H_
#define MLID_SRC_GAP_BUFFET_H_

#include <Eigen/Core>
#include <string>
#include <vector>

#include "mlid/gap.h"
#include "mlid/segment.h"

namespace mlid::internal {

/// A buffet fitted on the identify records: the candidate (effect "buffet", target the
/// channel, cost the Whittle negative log-likelihood (G-6) at the fit, score and ΔBIC
/// against the white spectrum of the same periodograms, G-7) and the term.
struct BuffetFit {
  GapCandidate candidate;
  GapBuffet buffet;
  /// The periodogram ordinates the likelihood sums over (the n of ΔBIC's k ln n).
  int num_ordinates = 0;
};

/// Fits the buffet spectrum (G-5) to the periodograms of `residuals` (per identify
/// segment, ny × N, z − y of the model selection ended with) in output `channel`, windows
/// `window_s` long, with α from row `alpha` of `regime` (per segment, ny × N: the model's
/// outputs y, free of the vane's noise, which would otherwise jitter the ramp) and Mach from
/// row `mach` (−1: none; the onset's Mach slope is estimated only when Mach spans more than
/// 0.05).
/// A peak found at the lowest frequency allowed (one ordinate above the lowest kept) is
/// not converged: a slow residual's tail, not buffet.
BuffetFit FitBuffet(const std::vector<Segment>& identify,
                    const std::vector<Eigen::MatrixXd>& residuals,
                    const std::vector<Eigen::MatrixXd>& regime, int channel,
                    const std::string& channel_name, int alpha, int mach, double window_s);

/// The RMS of one channel's residual v (1 × N) in units of the standard deviation the
/// noise σ and the buffet predict, √(Σ v_k² / Σ (σ² + b(α_k, M_k))) over the used samples
/// (G-8); α and Mach from rows alpha and mach (−1: none) of `regime` (ny × N, the model's
/// outputs on segment s).
double BuffetRmsRatio(const GapBuffet& buffet, const Segment& s, const Eigen::MatrixXd& regime,
                      const Eigen::RowVectorXd& v, int channel, int alpha, int mach, double sigma);

}  // namespace mlid::internal

#endif  // MLID_SRC_GAP_BUFFET_H_
