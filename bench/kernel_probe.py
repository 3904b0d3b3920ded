"""Can a compiled kernel keep the batched simulator's contract? A probe for issue 17.

The batched simulator (``telldrive.driving.batched``) must give stock highway-env's floats bit
for bit on any x86-64 CPU. A compiled kernel (numba) would remove numpy's per-call cost, which
is most of a batch step today (``env-throughput.md``: 13-24 ms of fixed cost per policy step).
Two questions decide whether it can:

1. **Agreement.** Do numba's elementary functions give numpy's floats here? Arithmetic and
   ``sqrt`` are IEEE-exact everywhere. The transcendental functions the simulation calls (sin,
   cos, tan, arctan, arcsin, arctan2; ``power`` in IDM) come from libm in numba, and from
   numpy's own loops in numpy, which can be SIMD code chosen by CPU (SVML on AVX-512). Upstream
   calls them on scalars and short arrays; the simulator on arrays. The probe compares, on
   random inputs over the simulation's ranges: numpy on an array, numpy on each scalar, math
   (libm), and numba (scalar loop and numpy-style array call inside a kernel).
2. **Speed.** One simulation step of B envs x V vehicles (IDM acceleration, the steering
   controller, the kinematic bicycle model; a stand-in for the real step, with the same kinds
   of operations and the same transcendental calls): numpy on arrays (what the batched
   simulator does), a numba kernel, and a hybrid (numba for the arithmetic, numpy for the
   transcendental calls, so that those stay on numpy's path whatever the CPU).

Needs numba, which is not a dependency of the project (``pip install numba`` in a separate
environment). Run: ``python bench/kernel_probe.py --out bench/results/kernel-probe.md``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import platform
import time
from pathlib import Path

import numpy as np

try:
    import numba
except ImportError as exc:  # pragma: no cover - a bench
    raise SystemExit("bench/kernel_probe.py needs numba: pip install numba") from exc

FUNCS = {
    # name: (numpy function, math function, input sampler)
    "sin": (np.sin, math.sin, lambda r, n: r.uniform(-2 * math.pi, 2 * math.pi, n)),
    "cos": (np.cos, math.cos, lambda r, n: r.uniform(-2 * math.pi, 2 * math.pi, n)),
    "tan": (np.tan, math.tan, lambda r, n: r.uniform(-1.2, 1.2, n)),
    "arctan": (np.arctan, math.atan, lambda r, n: r.uniform(-20, 20, n)),
    "arcsin": (np.arcsin, math.asin, lambda r, n: r.uniform(-1, 1, n)),
    "sqrt": (np.sqrt, math.sqrt, lambda r, n: r.uniform(0, 1e4, n)),
}


@numba.njit(cache=False)
def _nb_loop(kind: int, x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    for i in range(x.size):
        v = x[i]
        if kind == 0:
            out[i] = math.sin(v)
        elif kind == 1:
            out[i] = math.cos(v)
        elif kind == 2:
            out[i] = math.tan(v)
        elif kind == 3:
            out[i] = math.atan(v)
        elif kind == 4:
            out[i] = math.asin(v)
        else:
            out[i] = math.sqrt(v)
    return out


@numba.njit(cache=False)
def _nb_array(kind: int, x: np.ndarray) -> np.ndarray:
    if kind == 0:
        return np.sin(x)
    if kind == 1:
        return np.cos(x)
    if kind == 2:
        return np.tan(x)
    if kind == 3:
        return np.arctan(x)
    if kind == 4:
        return np.arcsin(x)
    return np.sqrt(x)


@numba.njit(cache=False)
def _nb_atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    out = np.empty_like(y)
    for i in range(y.size):
        out[i] = math.atan2(y[i], x[i])
    return out


@numba.njit(cache=False)
def _nb_pow(x: np.ndarray, p: float) -> np.ndarray:
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = x[i] ** p
    return out


def _ulps(a: np.ndarray, b: np.ndarray) -> int:
    ia, ib = a.view(np.int64), b.view(np.int64)
    return int(np.abs(ia - ib).max()) if a.size else 0


def agreement(n: int, seed: int) -> list[tuple[str, str, int, int]]:
    """(function, comparison, mismatches of n, largest difference in ulps)."""
    r = np.random.default_rng(seed)
    rows = []
    for kind, (name, (npf, mf, sample)) in enumerate(FUNCS.items()):
        x = sample(r, n)
        ref = npf(x)
        scalar = np.array([npf(np.float64(v)) for v in x])
        libm = np.array([mf(float(v)) for v in x])
        for label, other in (
            ("numpy scalar", scalar),
            ("math (libm)", libm),
            ("numba loop (math)", _nb_loop(kind, x)),
            ("numba np call", _nb_array(kind, x)),
        ):
            rows.append((name, label, int((other != ref).sum()), _ulps(ref, other)))
    y, x = r.uniform(-50, 50, n), r.uniform(-50, 50, n)
    ref = np.arctan2(y, x)
    for label, other in (
        (
            "numpy scalar",
            np.array([np.arctan2(np.float64(a), np.float64(b)) for a, b in zip(y, x, strict=True)]),
        ),
        ("math (libm)", np.array([math.atan2(a, b) for a, b in zip(y, x, strict=True)])),
        ("numba loop (math)", _nb_atan2(y, x)),
    ):
        rows.append(("arctan2", label, int((other != ref).sum()), _ulps(ref, other)))
    v = r.uniform(0, 2, n)
    for p in (2.0, 4.0):
        ref = np.power(v, p)
        for label, other in (
            ("numpy scalar", np.array([np.power(np.float64(a), p) for a in v])),
            ("math (libm)", np.array([math.pow(a, p) for a in v])),
            ("numba loop (x ** p)", _nb_pow(v, p)),
        ):
            rows.append((f"power(x, {p:g})", label, int((other != ref).sum()), _ulps(ref, other)))
    return rows


# -- one simulation step, three ways ----------------------------------------------------------

DT = 1 / 15
LENGTH, TAU_A, TAU_H, KP_LAT = 5.0, 0.6, 0.2, 1 / 0.6
A_MAX, B_COMF, T_GAP, S0, DELTA = 6.0, 3.0, 1.5, 7.0, 4.0
MAX_STEER = math.pi / 3


def step_numpy(s: dict[str, np.ndarray]) -> None:
    """IDM on the front gap, a lateral controller to the lane heading, the bicycle model."""
    v, gap, dv, v0 = s["v"], s["gap"], s["dv"], s["v0"]
    free = A_MAX * (1 - np.power(np.maximum(v, 0) / v0, DELTA))
    star = S0 + np.maximum(v * T_GAP + v * dv / (2 * math.sqrt(A_MAX * B_COMF)), 0)
    acc = free - A_MAX * np.power(star / np.maximum(gap, 1e-3), 2)
    lat = s["lat"]
    heading_ref = s["lane_heading"] + np.arcsin(np.clip(-KP_LAT * lat / np.maximum(v, 1e-3), -1, 1))
    heading_rate = (1 / TAU_H) * np.arctan2(
        np.sin(heading_ref - s["heading"]), np.cos(heading_ref - s["heading"])
    )
    steer = np.arctan(LENGTH / 2 / np.maximum(v, 1e-3) * heading_rate)
    steer = np.clip(steer, -MAX_STEER, MAX_STEER)
    beta = np.arctan(0.5 * np.tan(steer))
    h = s["heading"]
    s["x"] += v * np.cos(h + beta) * DT
    s["y"] += v * np.sin(h + beta) * DT
    s["heading"] = h + v * np.sin(beta) / (LENGTH / 2) * DT
    s["v"] = v + acc * DT
    s["gap"] = gap - dv * DT


@numba.njit(cache=False)
def _step_all(x, y, heading, v, gap, dv, v0, lat, lane_heading):
    c = 2 * math.sqrt(A_MAX * B_COMF)
    for i in range(v.size):
        vi = v[i]
        free = A_MAX * (1 - (max(vi, 0.0) / v0[i]) ** DELTA)
        star = S0 + max(vi * T_GAP + vi * dv[i] / c, 0.0)
        acc = free - A_MAX * (star / max(gap[i], 1e-3)) ** 2
        href = lane_heading[i] + math.asin(min(max(-KP_LAT * lat[i] / max(vi, 1e-3), -1.0), 1.0))
        d = href - heading[i]
        rate = (1 / TAU_H) * math.atan2(math.sin(d), math.cos(d))
        steer = math.atan(LENGTH / 2 / max(vi, 1e-3) * rate)
        steer = min(max(steer, -MAX_STEER), MAX_STEER)
        beta = math.atan(0.5 * math.tan(steer))
        h = heading[i]
        x[i] += vi * math.cos(h + beta) * DT
        y[i] += vi * math.sin(h + beta) * DT
        heading[i] = h + vi * math.sin(beta) / (LENGTH / 2) * DT
        v[i] = vi + acc * DT
        gap[i] = gap[i] - dv[i] * DT


def step_numba(s: dict[str, np.ndarray]) -> None:
    _step_all(s["x"], s["y"], s["heading"], s["v"], s["gap"], s["dv"], s["v0"], s["lat"],
              s["lane_heading"])  # fmt: skip


@numba.njit(cache=False)
def _hyb_a(v, gap, dv, v0, lat, lane_heading, acc, asin_arg):
    c = 2 * math.sqrt(A_MAX * B_COMF)
    for i in range(v.size):
        vi = v[i]
        free = A_MAX * (1 - (max(vi, 0.0) / v0[i]) ** DELTA)
        star = S0 + max(vi * T_GAP + vi * dv[i] / c, 0.0)
        acc[i] = free - A_MAX * (star / max(gap[i], 1e-3)) ** 2
        asin_arg[i] = min(max(-KP_LAT * lat[i] / max(vi, 1e-3), -1.0), 1.0)


@numba.njit(cache=False)
def _hyb_b(x, y, heading, v, gap, dv, acc, beta, cb, sb, sbeta):
    for i in range(v.size):
        vi = v[i]
        x[i] += vi * cb[i] * DT
        y[i] += vi * sb[i] * DT
        heading[i] = heading[i] + vi * sbeta[i] / (LENGTH / 2) * DT
        v[i] = vi + acc[i] * DT
        gap[i] = gap[i] - dv[i] * DT


def step_hybrid(s: dict[str, np.ndarray]) -> None:
    """The arithmetic compiled; every transcendental call a numpy call on the whole array."""
    v = s["v"]
    acc, arg = np.empty_like(v), np.empty_like(v)
    _hyb_a(v, s["gap"], s["dv"], s["v0"], s["lat"], s["lane_heading"], acc, arg)
    d = s["lane_heading"] + np.arcsin(arg) - s["heading"]
    rate = (1 / TAU_H) * np.arctan2(np.sin(d), np.cos(d))
    steer = np.clip(np.arctan(LENGTH / 2 / np.maximum(v, 1e-3) * rate), -MAX_STEER, MAX_STEER)
    beta = np.arctan(0.5 * np.tan(steer))
    hb = s["heading"] + beta
    _hyb_b(s["x"], s["y"], s["heading"], v, s["gap"], s["dv"], acc, beta, np.cos(hb),
           np.sin(hb), np.sin(beta))  # fmt: skip


def state(n: int, seed: int) -> dict[str, np.ndarray]:
    r = np.random.default_rng(seed)
    return {
        "x": r.uniform(0, 200, n),
        "y": r.uniform(-10, 10, n),
        "heading": r.uniform(-0.2, 0.2, n),
        "v": r.uniform(5, 25, n),
        "gap": r.uniform(10, 60, n),
        "dv": r.uniform(-3, 3, n),
        "v0": r.uniform(20, 30, n),
        "lat": r.uniform(-1, 1, n),
        "lane_heading": np.zeros(n),
    }


def timing(batch: int, vehicles: int, steps: int, rounds: int) -> dict[str, float]:
    """Microseconds per simulation step of the whole batch (median of rounds)."""
    n = batch * vehicles
    out: dict[str, float] = {}
    for name, fn in (("numpy", step_numpy), ("numba", step_numba), ("hybrid", step_hybrid)):
        fn(state(n, 0))  # compile
        times = []
        for _ in range(rounds):
            s = state(n, 0)
            t0 = time.perf_counter()
            for _ in range(steps):
                fn(s)
            times.append((time.perf_counter() - t0) / steps * 1e6)
        out[name] = float(np.median(times))
    return out


def same_trajectory(n: int, steps: int) -> dict[str, bool]:
    """Whether numba and hybrid end where numpy ends, bit for bit, after ``steps`` steps."""
    ref = state(n, 1)
    for _ in range(steps):
        step_numpy(ref)
    same = {}
    for name, fn in (("numba", step_numba), ("hybrid", step_hybrid)):
        s = state(n, 1)
        for _ in range(steps):
            fn(s)
        same[name] = all(np.array_equal(s[k], ref[k]) for k in ref)
    return same


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200_000, help="inputs per function")
    ap.add_argument("--vehicles", type=int, default=12)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    from numpy._core._multiarray_umath import __cpu_features__ as feats

    found = [k for k in ("AVX2", "FMA3", "AVX512F", "AVX512_SKX") if feats.get(k)]
    lines = [
        "# A compiled kernel under the bit-identity contract: a probe",
        "",
        f"Command: `python bench/kernel_probe.py --n {args.n} --vehicles {args.vehicles} "
        f"--steps {args.steps} --rounds {args.rounds}`  ",
        f"Date: {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {platform.machine()}, CPU features {', '.join(found)} (no "
        f"{', '.join(k for k in ('AVX512F', 'AVX512_SKX') if k not in found) or '-'})  ",
        f"Versions: Python {platform.python_version()}, numpy {np.__version__}, "
        f"numba {numba.__version__}",
        "",
        "## 1. Agreement with numpy's array call, on random inputs over the simulation's ranges",
        "",
        f"{args.n} inputs per function; mismatches and the largest difference in ulps.",
        "",
        "| function | compared with numpy on the array | mismatches | max ulps |",
        "|---|---|---:|---:|",
    ]
    for name, label, bad, ulps in agreement(args.n, 0):
        lines.append(f"| {name} | {label} | {bad} | {ulps} |")
    lines += [
        "",
        "## 2. One simulation step (IDM, steering, bicycle model), microseconds per batch step",
        "",
        f"{args.vehicles} vehicles per env, {args.steps} steps per round, median of "
        f"{args.rounds} rounds, one thread.",
        "",
        "| envs in the batch | vehicles | numpy | numba | hybrid | numba vs numpy "
        "| hybrid vs numpy |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for batch in (1, 16, 64):
        t = timing(batch, args.vehicles, args.steps, args.rounds)
        lines.append(
            f"| {batch} | {batch * args.vehicles} | {t['numpy']:.1f} | {t['numba']:.1f} | "
            f"{t['hybrid']:.1f} | {t['numpy'] / t['numba']:.1f}x | "
            f"{t['numpy'] / t['hybrid']:.1f}x |"
        )
    same = same_trajectory(16 * args.vehicles, 450)
    lines += [
        "",
        "Bit-identical to numpy after 450 steps of 16 x "
        f"{args.vehicles} vehicles: numba {same['numba']}, hybrid {same['hybrid']}.",
        "",
        f"Wall time: {time.perf_counter() - t0:.0f} s.",
    ]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
