"""The long checks of the waves (spec §10) against the spec's table of reference values.

    python benchmarks/waves.py                          # 16 seeds, K = 64
    python benchmarks/waves.py --seeds 4 --components 128 --out /tmp/waves.json

For each sea state of the table (calm, moderate, rough; long-crested, β_w = 0) and each craft
length (the catamaran 3.5 m, the Otter 2.0 m), over `--seeds` realisations with independent keys:

- realisation: H_s = 4 √(Σ A_k²/2) of the components against the table's 4 √m_0 (1 %), and the
  variance of the elevation ζ over a two-hour record (dt = 0.1 s) against m_0 (5 %);
- WF motion and drift, craft at rest at the origin heading ψ = −45° (β_w − ψ = 45°): σ(x_w),
  σ(ψ_w) and the mean drift force |τ_d| over the record against the table (5 %);
- encounter frequency: the craft heading into the waves (ψ = β_w + π) at U = 1 m/s over ground.
  The periodogram of x_w over the record (resolution 2π/T), averaged over the seeds and smoothed
  by a Gaussian kernel of standard deviation Δω_e = Δω (1 + 2 ω_0 U / g) (a component's bin
  mapped to encounter frequency at the peak, dω_e/dω = 1 + 2ωU/g), must peak within Δω_e of
  ω_0 + ω_0² U / g; at rest (Δω_e = Δω) within Δω of ω_0. Smoothed, because the raw periodogram
  of K sinusoids is K lines, one per bin, and the bins around the peak hold nearly equal power
  (the neighbour of the largest holds 88–99 % of its power): its largest band lands one band
  off or more for some sets of seeds.

The sea states draw independent keys (the seed `--seed` folded with the sea state's index).
Each check is judged on the mean over the seeds; one realisation's spread (the standard
deviation over the seeds and the share of seeds within the tolerance) is printed beside it.
Prints three Markdown tables and writes every number to JSON (`--out`, default
outputs/benchmarks/waves.json); float64.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj
from nmpc_jax.model.waves import GRAVITY

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Spec §10's table (continuous spectrum over [0.5 ω_0, 3 ω_0], long-crested, craft at rest).
TABLE = {
    "calm": {"m0": 0.003876, "sigma_x": (0.051, 0.057), "sigma_psi": (0.77, 1.01),
             "drift": (0.82, 0.47)},
    "moderate": {"m0": 0.015505, "sigma_x": (0.115, 0.121), "sigma_psi": (1.15, 1.39),
                 "drift": (3.27, 1.87)},
    "rough": {"m0": 0.062022, "sigma_x": (0.240, 0.246), "sigma_psi": (1.73, 1.95),
              "drift": (13.1, 7.48)},
}  # fmt: skip
CRAFTS = (("catamaran", 3.5), ("otter", 2.0))  # name, length L [m]
TOLERANCE = {"Hs": 0.01, "m0": 0.05, "sigma_x": 0.05, "sigma_psi": 0.05, "drift": 0.05}
DURATION, DT = 7200.0, 0.1  # the record [s]
SPEED = 1.0  # U [m/s], heading into the waves


class _Craft(NamedTuple):
    length: float


def _records(comp, length, ts, eta0, eta_dot):
    """ζ: (T,), η_w: (T, 3), τ_d: (T, 3) along the LF motion η(t) = η0 + η̇ t (ground rate η̇)."""
    craft = _Craft(length)

    def at(t):
        eta = eta0 + eta_dot * t
        eta_w, _ = nj.wave_motion(comp, t, eta, eta_dot, craft)
        return nj.wave_elevation(comp, t, eta), eta_w, nj.wave_drift(comp, t, eta, craft)

    return jax.lax.map(at, ts, batch_size=8192)


_records_jit = jax.jit(_records)


def _smoothed_peak(x, width):
    """The frequency [rad/s] of the peak of x's periodogram, averaged over the seeds and smoothed
    by a Gaussian kernel of standard deviation `width` [rad/s] (x: (S, T), the seeds' records)."""
    x = x - x.mean(axis=1, keepdims=True)
    power = np.mean(np.abs(np.fft.rfft(x, axis=1)) ** 2, axis=0)
    omega = 2 * math.pi * np.fft.rfftfreq(x.shape[1], DT)
    half = int(math.ceil(4 * width / omega[1]))
    offsets = omega[1] * np.arange(-half, half + 1)
    smoothed = np.convolve(power, np.exp(-0.5 * (offsets / width) ** 2), mode="same")
    return float(omega[int(np.argmax(smoothed))])


def _share_within(values, reference, tol):
    return float(np.mean(np.abs(np.asarray(values) / reference - 1) <= tol))


def measure(name: str, seeds: int, components: int, seed0: int) -> tuple[dict, list, list]:
    ref = TABLE[name]
    sea = nj.sea_state(name, direction=0.0, components=components)
    # one stream per sea state: with one key for all, the three would be scaled copies of one
    # realisation (the spectrum's shape in ω/ω_0 is the same for the three)
    stream = jax.random.fold_in(jax.random.key(seed0), list(TABLE).index(name))
    keys = jax.random.split(stream, seeds)
    comps = [nj.wave_components(sea, k) for k in keys]
    hs = np.array([4 * math.sqrt(float(jnp.sum(c.amplitudes**2)) / 2) for c in comps])
    m0_real = (hs / 4) ** 2
    ts = jnp.arange(0.0, DURATION, DT)
    w0 = sea.peak_frequency
    rest = (jnp.array([0.0, 0.0, -math.pi / 4]), jnp.zeros(3))
    ahead = (jnp.array([0.0, 0.0, math.pi]), jnp.array([-SPEED, 0.0, 0.0]))
    dw, dw_e = sea.bin_width, sea.bin_width * (1 + 2 * w0 * SPEED / GRAVITY)
    expected_moving = w0 + w0**2 * SPEED / GRAVITY

    m0_record = []
    craft_rows, encounter_rows = [], []
    for i, (craft, length) in enumerate(CRAFTS):
        sx, spsi, drift, x_rest, x_moving = [], [], [], [], []
        for comp in comps:
            zeta, eta_w, tau = (np.asarray(a) for a in _records_jit(comp, length, ts, *rest))
            if i == 0:
                m0_record.append(float(np.mean((zeta - zeta.mean()) ** 2)))
            sx.append(float(np.std(eta_w[:, 0])))
            spsi.append(math.degrees(float(np.std(eta_w[:, 2]))))
            drift.append(float(np.mean(np.hypot(tau[:, 0], tau[:, 1]))))
            x_rest.append(eta_w[:, 0])
            x_moving.append(np.asarray(_records_jit(comp, length, ts, *ahead)[1][:, 0]))
        row = {"sea": name, "craft": craft, "L": length}
        for key, values in (("sigma_x", sx), ("sigma_psi", spsi), ("drift", drift)):
            want = ref[key][i]
            row[key] = float(np.mean(values))
            row[f"{key}_ref"] = want
            row[f"{key}_err_%"] = 100 * (row[key] / want - 1)
            row[f"{key}_seed_sd_%"] = 100 * float(np.std(values)) / want
            row[f"{key}_seeds_within"] = _share_within(values, want, TOLERANCE[key])
            row[f"{key}_ok"] = abs(row[key] / want - 1) <= TOLERANCE[key]
            row[f"{key}_per_seed"] = values
        craft_rows.append(row)
        peak_rest = _smoothed_peak(np.stack(x_rest), dw)
        peak_moving = _smoothed_peak(np.stack(x_moving), dw_e)
        encounter_rows.append({
            "sea": name, "craft": craft, "U": SPEED,
            "peak_at_rest": peak_rest, "omega_0": w0, "dw": dw,
            "rest_offset_dw": (peak_rest - w0) / dw, "rest_ok": abs(peak_rest - w0) <= dw,
            "peak_moving": peak_moving, "expected": expected_moving, "dw_e": dw_e,
            "offset_dw_e": (peak_moving - expected_moving) / dw_e,
            "moving_ok": abs(peak_moving - expected_moving) <= dw_e,
        })  # fmt: skip
    hs_ref = 4 * math.sqrt(ref["m0"])
    sea_row = {
        "sea": name, "K": components, "seeds": seeds,
        "Hs": float(np.mean(hs)), "Hs_ref": hs_ref, "Hs_err_%": 100 * (np.mean(hs) / hs_ref - 1),
        "Hs_seed_sd_%": 100 * float(np.std(hs)) / hs_ref,
        "Hs_seeds_within": _share_within(hs, hs_ref, TOLERANCE["Hs"]),
        "Hs_ok": abs(np.mean(hs) / hs_ref - 1) <= TOLERANCE["Hs"],
        "m0_record": float(np.mean(m0_record)), "m0_ref": ref["m0"],
        "m0_err_%": 100 * (np.mean(m0_record) / ref["m0"] - 1),
        "m0_seed_sd_%": 100 * float(np.std(m0_record)) / ref["m0"],
        "m0_seeds_within": _share_within(m0_record, ref["m0"], TOLERANCE["m0"]),
        "m0_ok": abs(np.mean(m0_record) / ref["m0"] - 1) <= TOLERANCE["m0"],
        "record_vs_realisation_max_%": 100 * float(np.max(np.abs(
            np.asarray(m0_record) / m0_real - 1))),
        "Hs_per_seed": hs.tolist(), "m0_record_per_seed": m0_record,
    }  # fmt: skip
    return sea_row, craft_rows, encounter_rows


def main() -> None:
    from benchmarks.machine import machine_info
    from experiments import common

    common.enable_x64()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--components", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0, help="the first key's seed")
    ap.add_argument("--out", type=pathlib.Path,
                    default=ROOT / "outputs" / "benchmarks" / "waves.json")  # fmt: skip
    a = ap.parse_args()
    seas, crafts, encounters = [], [], []
    for name in TABLE:
        s, c, e = measure(name, a.seeds, a.components, a.seed)
        seas.append(s)
        crafts.extend(c)
        encounters.extend(e)
    checks = [r[k] for r in seas for k in ("Hs_ok", "m0_ok")]
    checks += [r[f"{k}_ok"] for r in crafts for k in ("sigma_x", "sigma_psi", "drift")]
    checks += [r[k] for r in encounters for k in ("rest_ok", "moving_ok")]
    common.write_json(a.out, {
        "argv": sys.argv, "machine": machine_info(), "tolerance": TOLERANCE,
        "duration_s": DURATION, "dt_s": DT, "all_ok": all(checks),
        "sea_states": seas, "crafts": crafts, "encounter": encounters,
    })  # fmt: skip
    pct = ".2f"
    print(common.markdown_table(seas, columns=[
        "sea", "K", "seeds", "Hs", "Hs_ref", "Hs_err_%", "Hs_seed_sd_%", "Hs_seeds_within",
        "Hs_ok", "m0_record", "m0_ref", "m0_err_%", "m0_seed_sd_%", "m0_seeds_within", "m0_ok",
        "record_vs_realisation_max_%"], formats={
        "Hs": ".4f", "Hs_ref": ".4f", "m0_record": ".6f", "m0_ref": ".6f", "Hs_err_%": pct,
        "Hs_seed_sd_%": pct, "m0_err_%": pct, "m0_seed_sd_%": pct,
        "record_vs_realisation_max_%": ".3f"}))  # fmt: skip
    cols = ["sea", "craft"]
    for k in ("sigma_x", "sigma_psi", "drift"):
        cols += [k, f"{k}_ref", f"{k}_err_%", f"{k}_seed_sd_%", f"{k}_seeds_within", f"{k}_ok"]
    print(common.markdown_table(crafts, columns=cols, formats={
        "sigma_x": ".4f", "sigma_psi": ".3f", "drift": ".3f", "sigma_x_err_%": pct,
        "sigma_psi_err_%": pct, "drift_err_%": pct, "sigma_x_seed_sd_%": pct,
        "sigma_psi_seed_sd_%": pct, "drift_seed_sd_%": pct}))  # fmt: skip
    four = ("peak_at_rest", "omega_0", "dw", "peak_moving", "expected", "dw_e")
    formats = {**dict.fromkeys(four, ".4f"), "rest_offset_dw": ".2f", "offset_dw_e": ".2f"}
    print(common.markdown_table(encounters, formats=formats))
    print(f"all checks within tolerance: {all(checks)}; JSON: {a.out}")


if __name__ == "__main__":
    main()
