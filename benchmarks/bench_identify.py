"""Benchmark of ``magman identify``: the fit of a 60 s log and its accuracy, against single shooting.

The log: ``magman simulate identify`` (60 s, seed 0) on the realistic plant with hidden values
(drag 0.13 kg/s, force scale 0.9, tilt 0.35 deg towards -60 deg, latency 31 ms; camera noise
0.3 mm), written as a run folder and read back from the files.

* magman: the multiple-shooting fit of the six default parameters over 0.5 s windows (target:
  <= 30 s on 2 cores), its errors against the hidden values in standard deviations.
* peer: ``scipy.optimize.least_squares`` on single shooting, the same six parameters plus the
  initial state, one simulation over the whole log with the logged currents from t = 0 (its
  default finite-difference Jacobian, at most ``PEER_EVALUATIONS`` evaluations): time, whether it
  converged, its residual RMS and parameter errors.

Usage: python benchmarks/bench_identify.py [--parallel]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from magman.cli.main import main as cli
from magman.identify import fit as fitting
from magman.identify import from_run, identify, parameters, simulation
from magman.identify.windows import cut_windows, guess_states
from magman.io.runlog import resolve_run

TRUTH = {"viscous_drag": 0.13, "force_scale": 0.9, "tilt_deg": 0.35, "tilt_azimuth_deg": -60.0, "latency": 0.031}
PEER_EVALUATIONS = 20


def make_log(folder: Path):
    plant = [f"b={TRUTH['viscous_drag']}", f"force_scale={TRUTH['force_scale']}", f"tilt_deg={TRUTH['tilt_deg']}",
             f"tilt_azimuth_deg={TRUTH['tilt_azimuth_deg']}", f"latency={TRUTH['latency']}"]
    args = ["simulate", "identify", "--duration", "60", "--seed", "0", "--out", str(folder), "--json"]
    for item in plant:
        args += ["--plant", item]
    assert cli(args) == 0
    return from_run(resolve_run("latest", folder))


def report(label: str, values: dict, stds: dict | None = None) -> None:
    for name, true in TRUTH.items():
        value = values[name]
        error = value - true
        extra = f", {abs(error) / stds[name]:.1f} std (std {stds[name]:.3g})" if stds else ""
        print(f"  {label:6s} {name:18s} {value:10.5g} (true {true:g}, error {error:+.3g}{extra})")


def single_shooting(log):
    """The peer: one simulation over the whole log from the start, fitted by least_squares' own Jacobian."""
    windows = cut_windows([log], log.duration - 0.1, min_frames=10)
    names = parameters.resolve_fit(parameters.DEFAULT_FIT)
    problem = fitting._Problem(windows, log.platform, names)
    theta0 = parameters.current_values(log.platform, names)
    z0 = problem.join(theta0, guess_states(windows))
    low, high = problem.bounds()
    z0 = np.minimum(np.maximum(z0, low), high)
    started, cpu = time.perf_counter(), time.process_time()
    solution = least_squares(problem.residuals, z0, bounds=(low, high), method="trf", x_scale=1.0,
                             max_nfev=PEER_EVALUATIONS)
    seconds, cpu = time.perf_counter() - started, time.process_time() - cpu
    theta, _ = problem.split(solution.x)
    values = dict(zip(names, theta, strict=True))
    tilt, azimuth = parameters.tilt_polar(values["tilt_x"], values["tilt_y"])
    values.update(tilt_deg=tilt, tilt_azimuth_deg=azimuth)
    rms = fitting._rms_distance(solution.fun)
    return seconds, cpu, solution, values, rms


def main() -> int:
    simulation.PARALLEL = "--parallel" in sys.argv
    with tempfile.TemporaryDirectory() as tmp:
        log = make_log(Path(tmp))
    print(f"log: {log.duration:.1f} s, {len(log.arrival)} frames, {len(log.t)} control ticks; "
          f"engine kernel {'parallel' if simulation.PARALLEL else 'serial'}")
    identify([log], ["force_scale"], bootstrap=0, max_iterations=2)  # compile outside the timing
    started, cpu = time.perf_counter(), time.process_time()
    result = identify([log])
    seconds, cpu = time.perf_counter() - started, time.process_time() - cpu
    params = result.public_params()
    print(f"magman identify (multiple shooting, {result.windows.count} windows of {result.windows.duration:g} s): "
          f"{seconds:.1f} s wall ({cpu:.1f} s CPU), {result.iterations} evaluations, converged {result.converged}, "
          f"RMS {1e3 * result.rms_before:.3f} -> {1e3 * result.rms_after:.3f} mm  (target <= 30 s)")
    report("magman", {k: v["value"] for k, v in params.items()}, {k: v["std"] for k, v in params.items()})
    print("  bootstrap / Jacobian std: " + ", ".join(
        f"{k} {v['bootstrap_std'] / v['std']:.2f}" for k, v in params.items()))
    peer_seconds, peer_cpu, solution, values, rms = single_shooting(log)
    print(f"peer least_squares single shooting over the whole log: {peer_seconds:.1f} s wall ({peer_cpu:.1f} s CPU), "
          f"{solution.nfev} "
          f"evaluations, status {solution.status} ({solution.message}), RMS {1e3 * rms:.2f} mm")
    report("peer", values)
    print(f"ratio: peer time / magman time = {peer_seconds / seconds:.2f} (CPU {peer_cpu / cpu:.2f}); "
          f"magman RMS {1e3 * result.rms_after:.3f} mm vs peer {1e3 * rms:.2f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
