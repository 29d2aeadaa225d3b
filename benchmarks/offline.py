"""Offline benchmark: core closed-loop steps/s, evaluation wall time, python-control baseline.

Run alone with ``.venv/bin/python benchmarks/offline.py`` (prints JSON) or through ``run.py``.

Baseline (python-control 0.10): ``control.interconnect`` refuses to mix a continuous plant with
a discrete controller ("Systems have incompatible timebases"), so the loop is simulated the way
a user of python-control would: the plant is a continuous ``control.nlsys`` (same two-mass
mechanics and parameters, amplifier saturation, Coulomb friction ``level * tanh(w / eps)`` plus
viscous friction, encoder quantisation in its output), the controller a discrete ``nlsys``
(``dt = Ts``) holding the same observer/LQG/``injected`` friction-model law as the core, and
each sample calls ``control.input_output_response`` of the plant over ``[t, t + Ts]`` with the
controller output held (ZOH), the controller being stepped with its ``output``/``dynamics``.
"""

from __future__ import annotations

import collections
import contextlib
import cProfile
import dataclasses
import io
import math
import os
import pstats
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from common import best_of, best_of_both, log, print_json  # noqa: E402

BASELINE_HORIZON = 0.1        # s of the reversal scenario (dwell, break-away, start of motion)
BASELINE_EPS = 1e-3           # rad/s, tanh smoothing velocity of the baseline's Coulomb friction
SCALES = (1.0, 0.5)
BENCH_SCENARIO = "reversal"


def _setup():
    from emps_control.scenario import Setup

    return Setup.load()


def _core_run(setup, controller, profile):
    from emps_control.scenario import load_force_of, run

    controller.reset(keep_adapted=False)
    return run(setup.plant, controller, profile, load_force_of(BENCH_SCENARIO))


def core_steps_per_s(setup, repeats: int = 5) -> dict:
    """Best-of closed-loop samples/s of ``scenario.run`` on the reversal scenario."""
    controller = setup.build_controller()
    profile = setup.profile(BENCH_SCENARIO)
    data = _core_run(setup, controller, profile)      # warm-up (imports, caches)
    n = len(data["time"])
    best, cpu, _ = best_of_both(lambda: _core_run(setup, controller, profile), repeats)
    return {"steps": n, "best_s": best, "steps_per_s": n / best, "steps_per_cpu_s": n / cpu,
            "mode": controller.compensation, "repeats": repeats}


def evaluation_wall_s(setup) -> dict:
    """Wall time of 3 scenarios x 5 modes x 2 disturbance bandwidth scales.

    With ``emps_control/evaluate.py`` present: its CLI ``main`` in this process with the
    arguments of ``emps_evaluate --scenario all --mode all --seeds 1
    --disturbance-bandwidth-scale 1.0 --disturbance-bandwidth-scale 0.5`` (its output
    swallowed), and its ``evaluate`` function
    alone. Without it: the same grid replicated (design + ``scenario.run`` + metrics each).
    """
    from emps_control import compensation
    from emps_control.scenario import SCENARIOS, load_force_of, metrics, run

    runs = len(SCENARIOS) * len(compensation.NAMES) * len(SCALES)
    try:
        import emps_control.evaluate as ev
    except Exception as exc:  # noqa: BLE001 - absent or half-written: replicate
        ev, reason = None, f"emps_control.evaluate not importable ({exc!r})"
    if ev is not None and callable(getattr(ev, "main", None)):
        argv = ["--scenario", "all", "--mode", "all", "--seeds", "1"]
        for scale in SCALES:
            argv += ["--disturbance-bandwidth-scale", str(scale)]
        sink = io.StringIO()
        start = time.perf_counter()
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            code = ev.main(argv)
        wall = time.perf_counter() - start
        out = {"wall_s": wall, "runs": runs, "exit_code": code,
               "method": "emps_control.evaluate.main(['--scenario', 'all', '--mode', 'all', "
                         "'--seeds', '1', "
                         "'--disturbance-bandwidth-scale', '1.0', "
                         "'--disturbance-bandwidth-scale', '0.5']) in-process"}
        if callable(getattr(ev, "evaluate", None)):
            start = time.perf_counter()
            ev.evaluate(setup, list(SCENARIOS), list(compensation.NAMES), list(SCALES))
            out["evaluate_function_s"] = time.perf_counter() - start
        return out
    reason = "emps_control.evaluate has no main" if ev is not None else reason
    start = time.perf_counter()
    for scale in SCALES:
        for scenario in SCENARIOS:
            for mode in compensation.NAMES:
                controller = setup.build_controller(mode, scale=scale)
                profile = setup.profile(scenario)
                data = run(setup.plant, controller, profile, load_force_of(scenario))
                metrics(scenario, profile, data, setup.plant.encoder_resolution)
    return {"wall_s": time.perf_counter() - start, "runs": runs,
            "method": f"replicated with Setup.build_controller + scenario.run ({reason})"}


# ----------------------------------------------------------------------------- baseline
def _python_control_systems(setup, controller):
    import control

    from emps_plant_sim.friction import Friction
    from emps_plant_sim.model import mechanics_matrices

    params, d = setup.plant, controller.design
    fmp = controller.friction_model.params
    a, b = mechanics_matrices(params, viscous=0.0)   # all friction in the nonlinearity
    fr = Friction.from_params(params)
    gear, res, sat = params.gear_ratio, params.encoder_resolution, params.saturation
    eps = BASELINE_EPS

    def plant_rhs(t, x, u, prm):
        w = x[4]
        level = fr.coulomb_pos if w >= 0.0 else -fr.coulomb_neg
        m_fr = level * math.tanh(w / eps) + fr.viscous * w
        return a @ x + b @ np.array([min(max(u[0], -sat), sat), m_fr])

    def plant_out(t, x, u, prm):
        return np.array([x[2], math.floor(gear * x[3] / res + 0.5) * res])

    k_d = float(d.K_d)

    def law(x, u):
        y, r = u[:2], u[2:]
        xc = x + d.M_aug @ (y - d.C @ x)
        if r[1] > 0:
            m = fmp.ms_pos_init
        elif r[1] < 0:
            m = fmp.ms_neg_init
        else:
            counts = round((r[0] - y[1]) / res)
            band = fmp.deadband_counts
            m = fmp.ms_pos_init if counts > band else fmp.ms_neg_init if counts < -band else 0.0
        u_fb = d.K_r @ r - d.K_p @ xc[:5] - d.K_u * xc[6]     # xc[6]: the previous command
        return xc, min(max(u_fb - k_d * (xc[5] + m), -sat), sat), m

    def ctrl_update(t, x, u, prm):
        xc, u_servo, m = law(x, u)
        return d.Phi @ xc + d.Gamma * u_servo + d.Gamma_E * m

    def ctrl_out(t, x, u, prm):
        return np.array([law(x, u)[1]])

    plant = control.nlsys(plant_rhs, plant_out, states=5, inputs=1, outputs=2, name="plant")
    ctrl = control.nlsys(ctrl_update, ctrl_out, states=7, inputs=6, outputs=1,
                         dt=d.sample_period, name="controller")
    return plant, ctrl


def python_control_baseline(setup, horizon: float = BASELINE_HORIZON, repeats: int = 2) -> dict:
    """Closed-loop samples/s of the python-control simulation (see module docstring)."""
    import control

    # Ideal sensors (the baseline's plant has none) and a delay of whole samples (a queue of
    # commands), so its trajectory can be checked against the core's.
    setup = dataclasses.replace(setup, plant=setup.plant.replace(
        **{"tacho.noise_std": 0.0, "tacho.adc_bits": 0}))
    delay = setup.plant.command_delay / setup.plant.sample_period
    if abs(delay - round(delay)) > 1e-9:
        raise ValueError(f"the baseline models whole samples of delay, not {delay:g}")
    controller = setup.build_controller("injected")
    plant, ctrl = _python_control_systems(setup, controller)
    profile = setup.profile(BENCH_SCENARIO)
    ts = controller.design.sample_period
    n = int(round(horizon / ts))
    gear = setup.plant.gear_ratio

    def loop():
        xp, xc = np.zeros(5), np.zeros(7)
        held = collections.deque([0.0] * int(round(delay)))   # commands still on their way
        u_log, pos_log = [], []
        for k in range(n):
            t = k * ts
            y = plant.output(t, xp, np.zeros(1))
            uc = np.array([y[0], y[1], *profile.sample(t)])
            u = float(ctrl.output(t, xc, uc)[0])
            xc = ctrl.dynamics(t, xc, uc)
            held.append(u)
            resp = control.input_output_response(plant, [t, t + ts], U=held.popleft(), X0=xp)
            xp = resp.states[:, -1]
            u_log.append(u)
            pos_log.append(gear * xp[3])
        return np.array(u_log), np.array(pos_log)

    best, cpu, (u_log, pos_log) = best_of_both(loop, repeats)
    ref = _core_run(setup, controller, profile)
    res = setup.plant.encoder_resolution
    return {
        "steps": n, "best_s": best, "steps_per_s": n / best, "steps_per_cpu_s": n / cpu,
        "horizon_s": horizon,
        "method": "continuous nlsys plant, per-sample input_output_response (RK45, ZOH input); "
                  "discrete nlsys controller (dt=Ts) stepped by output()/dynamics(); "
                  f"Coulomb friction level*tanh(w/{BASELINE_EPS:g} rad/s) + viscous; "
                  "interconnect() cannot mix continuous and discrete systems",
        "check_vs_core": {
            "max_position_diff_counts": float(np.max(np.abs(pos_log - ref["position"][1:n + 1]))
                                              / res),
            "max_u_servo_diff_V": float(np.max(np.abs(u_log - ref["u_servo"][:n]))),
        },
    }


# ----------------------------------------------------------------------------- profile
_PROFILE_GROUPS = {
    "reference Profile.sample": ("reference.py", "sample"),
    "Controller.step": ("controller.py", "step"),
    "  Observer.predict": ("observer.py", "predict"),
    "PlantSimulator.step": ("simulator.py", "step"),
    "  no-event spans (_no_event_span)": ("simulator.py", "_no_event_span"),
    "  stick/slip events (_span_with_events)": ("simulator.py", "_span_with_events"),
    "  _measure": ("simulator.py", "_measure"),
    "PlantSimulator.friction_torque": ("simulator.py", "friction_torque"),
}


def profile_core(setup) -> dict:
    """Profile one reversal run with cProfile, plus unprofiled per-component timings by replay."""
    from emps_control.scenario import run
    from emps_plant_sim.simulator import PlantSimulator

    controller = setup.build_controller()
    profile = setup.profile(BENCH_SCENARIO)
    data = _core_run(setup, controller, profile)
    controller.reset(keep_adapted=False)
    prof = cProfile.Profile()
    prof.runcall(run, setup.plant, controller, profile)
    stats = pstats.Stats(prof)
    total = max(v[3] for v in stats.stats.values())
    groups = {}
    for label, (fname, func) in _PROFILE_GROUPS.items():
        cum = sum(v[3] for k, v in stats.stats.items() if k[0].endswith(fname) and k[2] == func)
        groups[label] = round(100.0 * cum / total, 1)
    top = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:12]
    top_rows = [{"function": f"{os.path.basename(k[0])}:{k[1]}({k[2]})", "calls": v[1],
                 "tottime_ms": round(v[2] * 1e3, 2), "cumtime_ms": round(v[3] * 1e3, 2)}
                for k, v in top]

    # Unprofiled replay of each component over the same samples.
    n, ts = len(data["time"]), controller.design.sample_period
    times = [k * ts for k in range(n)]
    comp = {}
    t_ref, refs = best_of(lambda: [profile.sample(t) for t in times], 3)
    comp["reference sample"] = t_ref
    mv, mp = data["motor_velocity"].tolist(), data["measured_position"].tolist()

    def replay_controller():
        controller.reset(keep_adapted=False)
        for k in range(n):
            controller.step(mv[k], mp[k], refs[k])
    comp["controller step"] = best_of(replay_controller, 3)[0]
    u = data["u_servo"].tolist()

    def replay_plant():
        sim = PlantSimulator(setup.plant)
        for k in range(n):
            sim.measure()
            sim.step(u[k])
        return sim
    comp["plant step (+measure)"], sim = best_of(replay_plant, 3)
    comp["plant state read (x, friction_torque)"] = best_of(
        lambda: [(sim.x.tolist(), sim.friction_torque()) for _ in range(n)], 3)[0]
    run_best = best_of(lambda: _core_run(setup, controller, profile), 3)[0]
    comp["run loop bookkeeping (rest)"] = max(0.0, run_best - sum(comp.values()))
    return {"cprofile_percent_of_run": groups, "cprofile_top_tottime": top_rows,
            "replay_us_per_step": {k: round(v / n * 1e6, 2) for k, v in comp.items()},
            "run_us_per_step": round(run_best / n * 1e6, 2)}


def expm_latency(samples: int = 200) -> dict:
    """Latency of a 7x7 ``scipy.linalg.expm`` (what each stick/slip event calls ~10 times)."""
    import scipy.linalg

    from emps_plant_sim.model import mechanics_matrices

    a, b = mechanics_matrices(_setup().plant)
    aug = np.zeros((7, 7))
    aug[:5, :5], aug[:5, 5:] = a, b
    times = []
    for _ in range(samples):
        start = time.perf_counter()
        scipy.linalg.expm(aug * 1e-4)
        times.append(time.perf_counter() - start)
    times = np.array(times) * 1e6
    return {"expm_us_p50": round(float(np.percentile(times, 50)), 1),
            "expm_us_p90": round(float(np.percentile(times, 90)), 1),
            "expm_us_max": round(float(np.max(times)), 1)}


def _openblas_controls():
    """(path, set_num_threads, threads now) of every OpenBLAS loaded here (numpy's, scipy's)."""
    import ctypes

    import scipy.linalg  # noqa: F401 - make sure scipy's copy is loaded

    with open("/proc/self/maps", encoding="utf-8") as handle:
        paths = sorted({line.split()[-1] for line in handle
                        if "openblas" in line and line.split()[-1].startswith("/")})
    controls = []
    for path in paths:
        lib = ctypes.CDLL(path)
        for suffix in ("64_", ""):
            setter = getattr(lib, f"scipy_openblas_set_num_threads{suffix}", None)
            getter = getattr(lib, f"scipy_openblas_get_num_threads{suffix}", None)
            if setter is not None and getter is not None:
                setter.argtypes = [ctypes.c_int]
                controls.append((os.path.basename(path), setter, int(getter())))
                break
    return controls


@contextlib.contextmanager
def single_thread_blas():
    """Run the block with every loaded OpenBLAS on one thread (restored afterwards)."""
    controls = _openblas_controls()
    for _, setter, _default in controls:
        setter(1)
    try:
        yield bool(controls)
    finally:
        for _, setter, default in controls:
            setter(default)


def blas_threads_comparison(setup, rounds: int = 5) -> dict:
    """Core steps/s, expm latency and evaluation wall with OpenBLAS' default threads vs one.

    Switched in this process through OpenBLAS' own ``set_num_threads`` (both copies), rounds
    interleaved so that both settings see the same machine load.
    """
    controls = _openblas_controls()
    if not controls:
        return {"error": "no OpenBLAS with scipy_openblas_set_num_threads found"}

    def threads(n):
        for _, setter, default in controls:
            setter(default if n is None else n)

    controller = setup.build_controller()
    profile = setup.profile(BENCH_SCENARIO)
    n = len(_core_run(setup, controller, profile)["time"])
    best = {"default": float("inf"), "1": float("inf")}
    expm = {"default": [], "1": []}
    try:
        for _ in range(rounds):
            for label, count in (("default", None), ("1", 1)):
                threads(count)
                best[label] = min(best[label],
                                  best_of(lambda: _core_run(setup, controller, profile), 1)[0])
                expm[label].append(expm_latency(40))
        out = {"libraries": {name: default for name, _, default in controls}}
        for label in best:
            out[label] = {"steps_per_s": n / best[label],
                          "expm_us_p50": float(np.median([e["expm_us_p50"] for e in expm[label]])),
                          "expm_us_p90_worst": max(e["expm_us_p90"] for e in expm[label])}
        for label, count in (("default", None), ("1", 1)):
            threads(count)
            out[label]["evaluation_wall_s"] = evaluation_wall_s(setup)["wall_s"]
    finally:
        threads(None)
    out["steps_gain_single_thread"] = out["1"]["steps_per_s"] / out["default"]["steps_per_s"]
    out["evaluation_gain_single_thread"] = (out["default"]["evaluation_wall_s"]
                                            / out["1"]["evaluation_wall_s"])
    return out


def run_offline(with_blas_comparison: bool = True) -> dict:
    """All offline figures (see README)."""
    setup = _setup()
    log("offline: core closed loop (reversal, best of 7)")
    core = core_steps_per_s(setup, repeats=7)
    log(f"  {core['steps_per_s']:.0f} steps/s")
    log("offline: python-control baseline")
    base = python_control_baseline(setup)
    log(f"  {base['steps_per_s']:.0f} steps/s")
    log("offline: evaluation (3 scenarios x 5 modes x 2 scales)")
    evaluation = evaluation_wall_s(setup)
    log(f"  {evaluation['wall_s']:.2f} s ({evaluation['method']})")
    log("offline: profile (OpenBLAS on one thread)")
    with single_thread_blas():
        prof = profile_core(setup)
    result = {
        "offline_steps_per_s": core["steps_per_s"],
        "evaluation_wall_s": evaluation["wall_s"],
        "python_control_steps_per_s": base["steps_per_s"],
        "speedup_vs_python_control": core["steps_per_s"] / base["steps_per_s"],
        "speedup_vs_python_control_cpu": core["steps_per_cpu_s"] / base["steps_per_cpu_s"],
        "offline_core": core, "evaluation": evaluation, "python_control_baseline": base,
        "profile": prof, "expm_latency": expm_latency(),
        "openblas_num_threads_env": os.environ.get("OPENBLAS_NUM_THREADS"),
    }
    if with_blas_comparison:
        log("offline: OpenBLAS default threads vs 1 thread (interleaved, in-process)")
        result["blas_threads"] = blas_threads_comparison(setup)
        log(f"  single thread: x{result['blas_threads'].get('steps_gain_single_thread', 0):.2f}"
            " steps/s")
    return result


if __name__ == "__main__":
    sys.exit(print_json(run_offline()))
