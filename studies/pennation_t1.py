"""T1 (eq. 13 spring ratios) with the two readings of the pennation angle at rest (docs/model.md).

Table 1 of Knops et al. 2013 prints φE0 = 13.5° and φF0 = 12.6°; stickjax derives the rest angle
from the printed geometry, cos φ0 = sqrt(1 − (h/l0)²), which gives 13.95° and 11.48°. This study
evaluates a_E(45°) and a_F(110°) both ways and writes ``studies/results/pennation_t1.json``.
Run: ``python studies/pennation_t1.py`` (a second).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

import stickjax as sj  # noqa: E402
from stickjax.app.records import write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PRINTED_DEG = {"extensor": 13.5, "flexor": 12.6}
PUBLISHED = {"a_E_45deg": 0.0136, "a_F_110deg": 0.5808}


def spring_ratio(joint: sj.FTiJoint, gamma_deg: float, phi0_deg: dict[str, float] | None) -> float:
    """Eq. 13 with the rest pennation either derived from h/l0 (None) or as printed."""
    g = math.radians(gamma_deg)
    d = float(joint.lever_d_mm)
    forces = {}
    for muscle, shift in (("extensor", d * math.cos(g)), ("flexor", -2.0 * d * math.cos(g))):
        l0 = float(getattr(joint, f"{muscle}_l0_mm"))
        h = float(getattr(joint, f"{muscle}_h_mm"))
        l_min = float(getattr(joint, f"{muscle}_l_min_mm"))
        cos0 = math.sqrt(1 - (h / l0) ** 2) if phi0_deg is None else math.cos(math.radians(phi0_deg[muscle]))
        length = math.sqrt(l0**2 + shift**2 - 2 * l0 * shift * cos0)
        forces[muscle] = (length - l_min) ** 2 * math.sqrt(1 - (h / length) ** 2)
    return 0.5 * forces["extensor"] / forces["flexor"]


def main() -> dict:
    model, _ = sj.load_params(ROOT / "configs" / "params" / "fe.toml")
    joint = model.joint
    derived = {
        m: math.degrees(math.asin(float(getattr(joint, f"{m}_h_mm")) / float(getattr(joint, f"{m}_l0_mm"))))
        for m in PRINTED_DEG
    }
    rows = {}
    for name, phi0 in (("derived_from_h_over_l0", None), ("printed_table_1", PRINTED_DEG)):
        a_e, a_f = spring_ratio(joint, 45.0, phi0), spring_ratio(joint, 110.0, phi0)
        rows[name] = {
            "phi0_deg": phi0 or derived,
            "a_E_45deg": a_e,
            "a_F_110deg": a_f,
            "a_E_error_frac": a_e / PUBLISHED["a_E_45deg"] - 1,
            "a_F_error_frac": a_f / PUBLISHED["a_F_110deg"] - 1,
        }
    # the library's own eq. 13 is the derived reading
    rows["library_spring_ratio"] = {
        "a_E_45deg": float(joint.spring_ratio(jnp.deg2rad(45.0))),
        "a_F_110deg": float(joint.spring_ratio(jnp.deg2rad(110.0))),
    }
    record = {"study": "pennation_t1", "published": PUBLISHED, "readings": rows}
    out = ROOT / "studies" / "results" / "pennation_t1.json"
    write_json(out, record)  # with the git commit that made it
    print(json.dumps(rows, indent=2))
    return record


if __name__ == "__main__":
    main()
