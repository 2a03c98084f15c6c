// SPDX-License-Identifier: Apache-2.0
//
// What it shows: a flight record with coloured process noise (turbulence), for the case
// file estimate_gust.toml. The ATTAS short-period model (examples/models/attas_short_period.toml,
// Jategaonkar 2015, §4.21) with the parameters estimated there, and an angle-of-attack gust
// from a first-order shaping filter (process_noise_shaping.h),
//
//   α_g' = −ω α_g + f_g w,   ω = 2 rad/s,   σ_g = f_g / √(2ω) = 0.004 rad,
//
// simulated in continuous time (SimulateWithProcessNoise) and measured with white noise
// (σ 0.001 rad on α, 0.002 rad/s on q): 40 s at 0.02 s, an elevator 3-2-1-1 of
// ±0.02 rad every 10 s about the trim. The estimator never sees the gust itself.
//
//   simulate_gust examples/models/attas_short_period.toml attas_gust.csv
//
// Expected output: "wrote attas_gust.csv: 2000 samples (alpha gust omega = 2 rad/s,
// sigma_g = 0.004 rad; RMS of the gust 0.004 rad)" and a CSV record with the channels
// de [rad], alpha [rad], q [rad/s] and the true gust alpha_gust_true [rad].
#include <Eigen/LU>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <memory>

#include "mlid/mlid.h"  // the umbrella header

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: simulate_gust MODEL.toml OUT.csv\n";
    return 1;
  }
  try {
    const mlid::ModelDefinition m = mlid::LoadModelFile(argv[1]);
    auto model = std::make_shared<mlid::ShapedProcessNoiseModel>(
        m.model, std::vector<mlid::GustChannel>{{"alpha_gust", "alpha", true}});
    // Jategaonkar's estimates of the ATTAS short period (Z0 … Mde), then ω.
    const double theta[8] = {-8.98779e-3, -0.483362, 0.104198, 0.676322,
                             0.475234,    -4.92651,  -2.00573, -7.20806};
    const double omega = 2.0, sigma_g = 0.004, f_g = sigma_g * std::sqrt(2.0 * omega);
    Eigen::VectorXd truth(9);
    for (int j = 0; j < 8; ++j) truth[j] = theta[j];
    truth[8] = omega;
    // Trim at q = 0: the two state equations, linear in (α, δe).
    Eigen::Matrix2d a;
    a << theta[1], theta[3], theta[5], theta[7];
    const Eigen::Vector2d trim = a.partialPivLu().solve(Eigen::Vector2d(-theta[0], -theta[4]));

    const int n = 2000;
    const double dt = 0.02;
    mlid::Segment s;
    s.name = "attas gust";
    s.sample_time_s = dt;
    s.time_s = Eigen::VectorXd::LinSpaced(n, 0.0, dt * (n - 1));
    s.inputs.resize(1, n);
    for (int k = 0; k < n; ++k) {
      const double t = std::fmod(dt * k, 10.0);
      double de = 0.0;
      if (t >= 1.0 && t < 2.2) de = 0.02;
      if (t >= 2.2 && t < 3.0) de = -0.02;
      if (t >= 3.0 && t < 3.4) de = 0.02;
      if (t >= 3.4 && t < 3.8) de = -0.02;
      s.inputs(0, k) = trim[1] + de;
    }
    // The model file's initial state (the case starts there too), the gust at 0.
    s.initial_state = Eigen::Vector3d(m.initial_state[0], m.initial_state[1], 0.0);
    s.initial_state_free.assign(3, false);

    mlid::ProcessNoise process;
    process.spectral_density_sqrt = Eigen::Vector3d(0.0, 0.0, f_g);
    process.seed = 20261212;
    mlid::MeasurementNoise measurement;
    measurement.std_dev = Eigen::Vector2d(0.001, 0.002);
    measurement.seed = 1212;
    Eigen::MatrixXd z, x;
    std::string message;
    if (!mlid::SimulateWithProcessNoise(*model, truth, s, process, measurement, &z, &x, &message)) {
      std::cerr << "simulate_gust: " << message << "\n";
      return 3;
    }
    mlid::Record r("attas gust");
    r.set_time_s(s.time_s);
    r.AddChannel({"de", "rad", "rad", s.inputs.row(0).transpose()});
    r.AddChannel({"alpha", "rad", "rad", z.row(0).transpose()});
    r.AddChannel({"q", "rad/s", "rad/s", z.row(1).transpose()});
    r.AddChannel({"alpha_gust_true", "rad", "rad", x.row(2).transpose()});
    r.SetMetadata("generated_by", "examples/gust/simulate_gust.cc");
    r.SetMetadata("true omega_alpha_gust", "2");
    r.SetMetadata("true f_g", std::to_string(f_g));
    mlid::WriteCsvRecord(r, argv[2]);
    const double rms = std::sqrt(x.row(2).squaredNorm() / n);
    std::printf(
        "wrote %s: %d samples (alpha gust omega = %g rad/s, sigma_g = %g rad; RMS of the gust "
        "%.2g rad)\n",
        argv[2], n, omega, sigma_g, rms);
  } catch (const mlid::InputError& e) {
    std::cerr << "simulate_gust: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
