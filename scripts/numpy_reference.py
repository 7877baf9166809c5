#!/usr/bin/env python3
"""An independent numpy implementation of the paper-sim campaign, written
from shared/paper/REFERENCE-MODEL.md alone (none of hoverguard's code):
the reference that `runtime sim`'s campaigns are checked against, seed by
seed, and timed beside.

    python3 scripts/numpy_reference.py [--seeds 0..1000] [--json]
    python3 scripts/numpy_reference.py --against target/release/runtime [--seeds 0..1000] [--rounds 5]

It flies every seed under the three laws at once, one numpy array over
the seeds × laws flights, one Python iteration a 10 ms tick (the natural
way to vectorise a Monte-Carlo run in numpy: the ticks depend on each
other, the flights do not). The faults are Simulink's generator seeded
with each seed, as `runtime sim --rng simulink` (paper-sim's default).

With --against it times the two in turns, the order swapped each round,
and checks that they agree: each seed's RMSE within --tolerance.
"""

import argparse
import json
import subprocess
import sys
import time

import numpy as np

TICK = 0.01
TICKS = 3001  # 0 .. 30 s, both ends
OUTER_EVERY, SHARED_EVERY = 5, 20
LAWS = ("pd", "ftc1", "ftc2")

# plant (REFERENCE-MODEL.md, "Plant")
M, G, B = 0.5, 9.81, 0.05
R = 4 * 0.0762
TAU_A, TAU_F = 0.1, 0.05
SUBSTEPS = 5
Z0, Z_REF = 1.0, 0.5
# loops
KP1, KD1, KP2, KI2 = 1.0, 0.1, 10.0, 10.0
W11, W22, J_TH = 2.0, 0.5, 0.2
KA_POS, KA_NEG, K_E, K_S = 0.3, 0.1, 1.7, 0.01
# faults: δ = 0.01 + 0.19·u_j in the closed windows, draw j for ticks 20j…20j+19
WINDOWS = ((500, 600), (1500, 1700), (2500, 2800))


def simulink_draws(seeds, n):
    """n draws of Simulink's Uniform Random Number block for each seed
    (Park–Miller minimal standard), shape (len(seeds), n)."""
    s = np.asarray(seeds, dtype=np.int64) & 0xFFFFFFFF
    a, b = s >> 16, s & 0x8000
    x = ((((s - (a << 16)) + b) << 16) + b + a) & 0xFFFFFFFF
    x = np.where(x < 1, 1144108930, np.minimum(x, 2147483646))
    out = np.empty((len(s), n))
    for j in range(n):
        # 16807·x < 2^46: exact in int64, the same as Schrage's method
        x = (16807 * x) % 2147483647
        out[:, j] = x * 4.6566128752457969e-10
    return out


def deltas(seeds):
    """δ of every tick and seed, shape (TICKS, len(seeds))."""
    u = simulink_draws(seeds, (TICKS + SHARED_EVERY - 1) // SHARED_EVERY)
    k = np.arange(TICKS)
    d = (0.01 + 0.19 * u[:, k // SHARED_EVERY]).T
    on = np.zeros(TICKS, dtype=bool)
    for lo, hi in WINDOWS:
        on[lo : hi + 1] = True
    return np.where(on[:, None], d, 0.0)


def derivs(z, v, t, xf, uz, vr):
    zc = np.maximum(z, 1.02 * R / 4)
    t_ge = t / (1.0 - R * R / (16.0 * zc * zc))
    return v, t_ge / M - (B / M) * v - G, (uz - t) / TAU_A, (vr - xf) / TAU_F


def fly(seeds):
    """Each seed's RMSE of z_ref − z over [5, 30] s under each law."""
    n = len(seeds)
    law = np.repeat(np.arange(3), n)  # flights: pd × seeds, ftc1 × seeds, ftc2 × seeds
    is_pd, is_ftc1 = law == 0, law == 1
    dl = deltas(seeds)
    f = 3 * n
    z, v, t, xf = np.full(f, Z0), np.zeros(f), np.zeros(f), np.zeros(f)
    y_in_prev, integ = np.full(f, Z0), np.zeros(f)
    y_r_prev = np.full(f, Z0)
    y_r = dy_r = y_i = np.zeros(f)
    e_prev = Z_REF - z
    e_prev_smc = np.zeros(f)
    v_ref = np.zeros(f)
    sq = np.zeros(f)
    h = TICK / SUBSTEPS
    for k in range(TICKS):
        delta = np.tile(dl[k], 3)
        y = z + delta
        if k % SHARED_EVERY == 0:
            y_r, y_i = y, v
            dy_r = (y_r - y_r_prev) / (SHARED_EVERY * TICK)
            y_r_prev = y_r
        if k % OUTER_EVERY == 0:
            dt = OUTER_EVERY * TICK
            e = Z_REF - z  # y_v = z: SLAM noiseless
            u_pd = KP1 * e + KD1 * (e - e_prev) / dt
            r1, r2 = y_r - z, dy_r - y_i
            fault = np.sqrt(W11 * r1 * r1 + W22 * r2 * r2) > J_TH
            u_ftc1 = u_pd + np.where(r2 > 0, KA_POS, KA_NEG) * r2
            de = (e - e_prev_smc) / dt
            u_ftc2 = K_E * de - K_S * np.sign(de + K_E * e)
            u_ftc = np.where(is_ftc1, u_ftc1, u_ftc2)
            v_ref = np.where(fault & ~is_pd, u_ftc, u_pd)
            e_prev = e_prev_smc = e
        # inner loop, eq. 19
        e_v = np.clip(xf, -1.0, 1.0) - (y - y_in_prev) / TICK
        y_in_prev = y
        u_v = np.clip(KP2 * e_v + integ, -G / 2, G / 2)
        integ = integ + KI2 * TICK * e_v
        uz = M * (G + u_v)
        if k >= 500:
            err = Z_REF - z
            sq += err * err
        for _ in range(SUBSTEPS):
            k1 = derivs(z, v, t, xf, uz, v_ref)
            k2 = derivs(*(s + 0.5 * h * d for s, d in zip((z, v, t, xf), k1)), uz, v_ref)
            k3 = derivs(*(s + 0.5 * h * d for s, d in zip((z, v, t, xf), k2)), uz, v_ref)
            k4 = derivs(*(s + h * d for s, d in zip((z, v, t, xf), k3)), uz, v_ref)
            z, v, t, xf = (
                s + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
                for s, a, b, c, d in zip((z, v, t, xf), k1, k2, k3, k4)
            )
    rmse = np.sqrt(sq / (TICKS - 500))
    return {name: rmse[i * n : (i + 1) * n].tolist() for i, name in enumerate(LAWS)}


def seed_range(text):
    a, _, b = text.partition("..")
    try:
        a, b = int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: `{text}` is not A..B")
    if not 0 <= a < b:
        raise argparse.ArgumentTypeError(f"--seeds: `{text}` is empty")
    return list(range(a, b))


def run_runtime(runtime, seeds):
    cmd = [runtime, "sim", "--scenario", "paper-sim", "--rng", "simulink"]
    cmd += ["--seeds", f"{seeds[0]}..{seeds[-1] + 1}", "--json"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    s = time.perf_counter() - t0
    c = json.loads(out)["controllers"]
    return s, {name: c[name]["rmse"]["per_seed"] for name in LAWS}


def against(a, seeds):
    rounds = []
    for r in range(a.rounds):
        order = ("numpy", "runtime") if r % 2 == 0 else ("runtime", "numpy")
        row = {}
        for who in order:
            if who == "numpy":
                t0 = time.perf_counter()
                ref = fly(seeds)
                row["numpy_s"] = time.perf_counter() - t0
            else:
                row["runtime_s"], got = run_runtime(a.against, seeds)
        row["ratio"] = row["numpy_s"] / row["runtime_s"]
        rounds.append(row)
        print(
            f"round {r + 1}: numpy {row['numpy_s']:.2f} s, runtime {row['runtime_s']:.3f} s, "
            f"ratio {row['ratio']:.1f}",
            file=sys.stderr,
        )
    worst = {}
    for name in LAWS:
        d = [abs(x - y) for x, y in zip(ref[name], got[name])]
        i = max(range(len(d)), key=d.__getitem__)
        worst[name] = {"seed": seeds[i], "abs_diff": d[i], "numpy": ref[name][i], "runtime": got[name][i]}
    ratios = sorted(r["ratio"] for r in rounds)
    report = {
        "seeds": [seeds[0], seeds[-1] + 1],
        "flights": 3 * len(seeds),
        "rounds": rounds,
        "ratio_median": ratios[len(ratios) // 2],
        "ratio_range": [ratios[0], ratios[-1]],
        "worst_rmse_difference": worst,
        "tolerance": a.tolerance,
        "agree": all(w["abs_diff"] <= a.tolerance for w in worst.values()),
    }
    print(json.dumps(report, indent=2))
    return 0 if report["agree"] else 1


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=seed_range, default=list(range(1000)))
    p.add_argument("--json", action="store_true", help="per-seed RMSE as JSON")
    p.add_argument("--against", metavar="RUNTIME", help="time and check beside this runtime binary")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--tolerance", type=float, default=1e-9, help="largest RMSE difference allowed [m]")
    a = p.parse_args()
    if a.rounds < 1:
        p.error("--rounds: must be at least 1")
    if a.against:
        return against(a, a.seeds)
    t0 = time.perf_counter()
    res = fly(a.seeds)
    s = time.perf_counter() - t0
    if a.json:
        print(json.dumps({"seeds": [a.seeds[0], a.seeds[-1] + 1], "seconds": s, "rmse": res}))
    else:
        for name in LAWS:
            print(f"{name}: seed {a.seeds[0]} RMSE {res[name][0]:.5f}, mean {np.mean(res[name]):.5f}")
        print(f"{3 * len(a.seeds)} flights in {s:.2f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
