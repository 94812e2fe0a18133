"""Relabel the provenance of a parameter file written before the closed vocabulary (2026-12-16).

Bare ``published`` gains where (Table 1, section 2.2); the tibia and femur inertias become
``derived``; ``calibrated:`` labels that name no committed job (hand-tuned probes, MODEL.md
ranges, smooth stand-ins, the hand-chosen leg start) become ``reconstructed``; the PR/LD springs
scaled by I_FT/I_T become ``derived``; ``calibrated: --set override`` becomes ``override: --set``.
Values are not touched. This is how ``configs/params/*.toml`` and
``studies/results/fit_fti/params.fitted.toml`` were migrated.

Run: ``python studies/relabel_provenance.py FILE.toml [...]`` (rewrites the files in place).
"""

from __future__ import annotations

import re
import sys


def published_where(key: str) -> str | None:
    leaf = key.split(".")[-1]
    if leaf == "inertia_tibia_g_mm2":
        return None  # derived
    if leaf.startswith("k_"):
        return "published: Knops et al. 2013 Table 1 (spring constants, pairs as in MODEL.md section 2)"
    if leaf == "gamma_threshold_deg":
        return "published: Knops et al. 2013 section 2.2 (gamma_thrFE, fCO)"
    if leaf == "beta_threshold_fe_deg":
        return "published: Knops et al. 2013 section 2.2 (beta_thrFE)"
    return "published: Knops et al. 2013 Table 1 (muscle and lever geometry)"


def inertia(key: str) -> str:
    if key.startswith(("pr.", "ld.")):
        return "derived: eq. 3 I_FT from Table 2 masses and lengths (femur 0.006 g, tibia 0.002 g, 12 mm each)"
    return "derived: I_T = m_T l_T^2 / 3 from Table 2 (0.002 g, 12 mm), not the table's 0.288"


def inner(key: str, p: str) -> str:
    if p == "published":
        return published_where(key) or inertia(key)
    m = re.match(r"^analogue: FE system value \((.*)\)$", p)
    if m:
        return f"analogue: FE system value ({inner(key, m.group(1))})"
    m = re.match(r"^calibrated: (.*)$", p)
    if m:
        rest = m.group(1)
        if re.match(r"^studies/\S+\.py", rest):
            return p
        if rest.startswith("FE value x I_FT/I_T"):
            return "derived: " + rest
        if rest.startswith("--set"):
            return "override: --set"
        if rest.startswith("hand-chosen start for the leg calibration"):
            return "reconstructed: " + rest.replace(", not yet calibrated", ", chosen by hand")
        return "reconstructed: " + rest
    return p


def relabel_file(path: str) -> None:
    """Rewrite one parameter file's provenance labels in place (values untouched)."""
    out, table = [], ""
    with open(path) as fh:
        lines = fh.read().splitlines()
    for line in lines:
        header = re.match(r"^\[(.+)\]$", line)
        if header:
            table = header.group(1) + "."
        m = re.match(r'^(\w+) = \{ value = (.*), provenance = "(.*)" \}$', line)
        if m:
            key = table + m.group(1)
            line = f'{m.group(1)} = {{ value = {m.group(2)}, provenance = "{inner(key, m.group(3))}" }}'
        out.append(line)
    with open(path, "w") as fh:
        fh.write("\n".join(out) + "\n")


if __name__ == "__main__":
    for path in sys.argv[1:]:
        relabel_file(path)
