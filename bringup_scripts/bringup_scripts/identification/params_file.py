"""The tuned params file: the nominal file's keys and sections, the identified values with a
comment saying how each was obtained."""

from __future__ import annotations

from bringup_scripts.identification.regressor import JOINTS, PARAMETERS, BASE_NAMES
from bringup_scripts.identification.estimate import INERTIAL
from bringup_scripts.identification.result import Identification
from bringup_scripts.params_yaml import section_lines, yaml_value


# ----------------------------------------------------------------------------- output files
_UNITS = {"base1": "m", "base2": "m", "L1": "m", "L2": "m", "lc1": "m", "lc2": "m", "m1": "kg", "m2": "kg",
          "J1": "kg m^2", "J2": "kg m^2", "mp": "kg", "platform_inertia": "kg m^2", "working_mode": "",
          "home": "m", "friction_viscous": "N m s/rad", "friction_coulomb": "N m",
          "friction_velocity_eps": "rad/s", "kp": "N m/rad", "kd": "N m s/rad", "tau_max": "N m"}


def params_yaml(ident: Identification, nominal_source: str, extra_sections: dict | None = None,
                when: str | None = None) -> str:
    """The tuned params file: the preset's keys, tuned values, comments saying where each came from.

    ``extra_sections``: the nominal file's other sections (shaper, plant, sensor ...), kept as
    they are.
    """
    e, t, nom = ident.estimate, ident.tuned, ident.nominal
    ci = {n: (float(v), float(c)) for n, v, c in zip(BASE_NAMES, e.values, e.ci95)}
    lines = [
        f"# Tuned by `pkm identify`{' on ' + when if when else ''}: {len(ident.sources) or 1} recording(s), "
        f"{ident.duration_s:.1f} s of joint states, {e.samples} samples fitted.",
        f"# Nominal model: {nominal_source}. Geometry, gains, limits and working mode are the nominal ones;",
        "# the masses, inertias and friction below come from linear least squares on the constrained",
        "# dynamics (docs/identification.md). Identified base parameters (95 % intervals):",
    ]
    for name, unit in PARAMETERS[:4]:
        v, c = ci[name]
        lines.append(f"#   {name:18s} = {v:.6g} ± {c:.2g} {unit}")
    lines += [f"# fit residual {e.residual_rms:.3g} N m rms of {e.torque_rms:.3g} N m; position noise "
              f"{ident.noise_rad:.2g} rad; differentiation low-pass "
              + (f"{ident.cutoff_hz:g} Hz" if ident.cutoff_hz else "none (noise-free positions)") + ".",
              "/**:", "  ros__parameters:"]
    flat = t.to_flat()
    sections: dict[str, list[tuple[str, object]]] = {}
    for key, v in flat.items():
        sec, short = key.split(".", 1)
        sections.setdefault(sec, []).append((short, v))
    for sec, items in sections.items():
        lines.append(f"    {sec}:")
        for short, v in items:
            unit = _UNITS.get(short, "")
            if short in INERTIAL:
                note = ident.how.get(short, "")
                note = f"{note} (nominal {getattr(nom, short):.6g})"
            elif short == "platform_inertia":
                v0, c = ci["platform_inertia"]
                note = f"identified, ± {c:.2g}" + (" (held at 0: the estimate was negative)"
                                                 if "platform_inertia" in e.bounded else "")
            elif short in ("friction_viscous", "friction_coulomb"):
                cis = [ci[f"{short}.{j}"][1] for j in JOINTS]
                held = [j for j in JOINTS if f"{short}.{j}" in e.bounded]
                note = "identified, ± [" + ", ".join(f"{c:.2g}" for c in cis) + "]" + \
                    (f" (held at 0: {', '.join(held)})" if held else "")
            else:
                note = "nominal"
            text = f"      {short}: {yaml_value(v)}"
            lines.append(f"{text:44s} # {unit + ', ' if unit else ''}{note}")
    for sec, body in (extra_sections or {}).items():
        if sec in sections or not isinstance(body, dict):
            continue
        lines.append(f"    {sec}:                                    # as in the nominal file")
        lines += section_lines(sec, body)[1:]
    return "\n".join(lines) + "\n"


def nominal_sections(path) -> dict:
    """Sections of a params file other than robot, control and limits (node settings), nested."""
    from pkm_msgs_py.robot import load_flat_params

    out: dict = {}
    for key, v in load_flat_params(path).items():
        parts = key.split(".")
        if parts[0] in ("robot", "control", "limits") or len(parts) < 2:
            continue
        d = out
        for part in parts[:-1]:
            d = d.setdefault(part, {})
        d[parts[-1]] = v
    return out
