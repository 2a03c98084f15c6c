# SPDX-License-Identifier: Apache-2.0
"""Estimate the shipped HFB-320 example through Python and plot measured against model.

What it shows: the mlid module's round trip in a dozen lines — load a case file, run the
output-error estimate with an iteration callback, print the estimates with their
Cramér-Rao and corrected standard deviations, and overlay the measured outputs with the
identified model's (matplotlib, Agg backend: no display needed).

    PYTHONPATH=build/python /usr/bin/python3 examples/python/plot_fit.py --out fit.png

Expected output (docs/python.md has the full run): six iterations, converged, Cmq
-26.94 ± 0.34 (Cramér-Rao σ) against the record's true -27.06, and the file fit.png with
one panel per output. Run from the repository root (CTest runs it as example_python_plot_fit).
"""
import argparse
import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)

import mlid  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--case", default=os.path.join("examples", "hfb320", "estimate.toml"))
parser.add_argument("--out", default="hfb320_fit.png", help="PNG to write")
args = parser.parse_args()

# %% Load the case and estimate, printing the CLI's iteration lines as they come.
case = mlid.load_case(args.case)
print(case)


def show(iteration):
    print(mlid.format_iteration(iteration, header=iteration.iteration == 0), end="")


result = case.estimate(callback=show)
print(result.brief_report())

# %% The estimates against the truth the simulated record carries in its metadata.
truth = case.records[0].metadata
print(f"{'parameter':10} {'estimate':>12} {'CR sigma':>10} {'corr. sigma':>11} {'true':>10}")
for p in result.parameters:
    true = float(truth.get("true " + p.name, "nan"))
    print(f"{p.name:10} {p.value:12.5f} {p.cramer_rao_sigma:10.5f} "
          f"{p.corrected_sigma:11.5f} {true:10.5f}")

# %% Measured vs model, one panel per output, angles in degrees for reading.
(history,) = result.time_histories
n = len(history.outputs)
fig, axes = plt.subplots(n, 1, figsize=(8, 1.6 * n), sharex=True)
for i, (ax, name, unit) in enumerate(zip(axes, history.outputs, history.output_units)):
    scale, shown = (180.0 / math.pi, unit.replace("rad", "deg")) if "rad" in unit else (1.0, unit)
    ax.plot(history.time, history.measured[:, i] * scale, color="0.55", lw=1.2, label="measured")
    ax.plot(history.time, history.model[:, i] * scale, color="C3", lw=1.0, label="model")
    ax.set_ylabel(f"{name}\n[{shown}]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3)
axes[0].legend(loc="upper right", fontsize=7, ncol=2)
axes[0].set_title(f"{case.name}: output error, {result.iterations} iterations", fontsize=9)
axes[-1].set_xlabel("time [s]")
fig.tight_layout()
fig.savefig(args.out, dpi=110)
print(f"wrote {args.out}: {n} outputs, {len(history.time)} samples")
