"""What identification says, for people: the poles nominal vs tuned at the visited points, a
Markdown report and the pole plot."""

from __future__ import annotations

import math
from pathlib import Path
from bringup_scripts.identification.result import IDENTIFIABLE, Identification




def pole_rows(ident: Identification) -> list[dict]:
    """One row per move and mode: identified (free decay) vs tuned and nominal model poles."""
    rows = []
    for d in ident.decays:
        tuned = d.model.get("tuned") or []
        nominal = d.model.get("nominal") or []
        for i, label in enumerate(("low", "high")):
            row = {"move": d.index, "goal": list(d.goal), "mode": label,
                   "identified_f_hz": d.f_hz[i] if i < len(d.f_hz) else None,
                   "identified_zeta": d.zeta[i] if i < len(d.zeta) else None,
                   "tuned_f_hz": tuned[i]["f_hz"] if i < len(tuned) else None,
                   "tuned_zeta": tuned[i]["zeta"] if i < len(tuned) else None,
                   "nominal_f_hz": nominal[i]["f_hz"] if i < len(nominal) else None,
                   "nominal_zeta": nominal[i]["zeta"] if i < len(nominal) else None,
                   "fit_pct": d.fit_pct, "note": d.note}
            rows.append(row)
    return rows


def _num(v, fmt: str = ".4g") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def report_markdown(ident: Identification) -> str:
    e = ident.estimate
    lines = ["# Identification", "",
             f"{len(ident.sources) or 1} recording(s), {ident.duration_s:.1f} s of joint states, {e.samples} "
             f"samples fitted; position noise {ident.noise_rad:.2g} rad; low-pass "
             + (f"{ident.cutoff_hz:g} Hz" if ident.cutoff_hz else "none") + ".", "",
             "## Base parameters (linear least squares, 95 % intervals)", "",
             "| parameter | nominal | estimate | ± 95 % | unit |", "|---|---:|---:|---:|---|"]
    for row in ident.parameter_table():
        held = " (held at 0)" if row["held_at_zero"] else ""
        lines.append(f"| {row['name']} | {_num(row['nominal'], '.6g')} | "
                     f"{_num(row['estimate'], '.6g')}{held} | "
                     f"{_num(row['ci95'], '.2g')} | {row['unit']} |")
    lines += ["", f"Fit residual {e.residual_rms:.3g} N m rms against {e.torque_rms:.3g} N m rms of the "
              f"projected torques ({100 * e.residual_rms / max(e.torque_rms, 1e-300):.2f} %); condition "
              f"number of the scaled regressor {e.condition:.3g}; residual correlation length "
              f"{e.correlation_length:.1f} samples (the intervals account for it).", "",
              "## The tuned robot", "", "| parameter | nominal | tuned | how |", "|---|---:|---:|---|"]
    for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia", "friction_viscous", "friction_coulomb"):
        if not hasattr(ident.nominal, k):
            continue
        a, b = getattr(ident.nominal, k), getattr(ident.tuned, k)
        fa = ", ".join(f"{x:.4g}" for x in a) if isinstance(a, tuple) else f"{a:.6g}"
        fb = ", ".join(f"{x:.4g}" for x in b) if isinstance(b, tuple) else f"{b:.6g}"
        lines.append(f"| {k} | {fa} | {fb} | {ident.how.get(k, '')} |")
    lines += ["", "Identifiable: " + "; ".join(IDENTIFIABLE["combinations"]) + "; "
              + ", ".join(IDENTIFIABLE["individually"]) + ". " + IDENTIFIABLE["not identifiable"] + ".", "",
              "## Free decays: identified modes vs the model's poles at the goal", "",
              "| move | goal | mode | identified f [Hz] | ζ | tuned f [Hz] | ζ | nominal f [Hz] | ζ |",
              "|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in pole_rows(ident):
        g = f"({r['goal'][0]:.3f}, {r['goal'][1]:.3f})"
        lines.append(f"| {r['move']} | {g} | {r['mode']} | {_num(r['identified_f_hz'])} | "
                     f"{_num(r['identified_zeta'], '.3f')} | {_num(r['tuned_f_hz'])} | "
                     f"{_num(r['tuned_zeta'], '.3f')} | "
                     f"{_num(r['nominal_f_hz'])} | {_num(r['nominal_zeta'], '.3f')} |")
    lines += ["", "The decay's damping includes the Coulomb friction's, which the linearised model "
              "leaves out (it is not linearisable at rest): with Coulomb friction the identified ζ is "
              "above the model's."]
    return "\n".join(lines) + "\n"


def plot_poles(ident: Identification, path) -> Path:
    """Identified (free decay) vs tuned and nominal model modes, per move: f and ζ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from bringup_scripts.plots import save

    rows = pole_rows(ident)
    fig, axs = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, key, label in ((axs[0], "f_hz", "f [Hz]"), (axs[1], "zeta", "ζ")):
        for src, marker, color in (("identified", "o", "k"), ("tuned", "x", "tab:blue"),
                                   ("nominal", "+", "tab:red")):
            for mode, ls in (("low", "-"), ("high", "--")):
                pts = [(r["move"], r[f"{src}_{key}"]) for r in rows if r["mode"] == mode
                       and r[f"{src}_{key}"] is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, marker=marker, ls="none", color=color,
                            label=f"{src} ({mode})", alpha=0.9 if mode == "low" else 0.6)
        ax.set(xlabel="move", ylabel=label)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=8, ncol=3)
    fig.suptitle("Free decays after each move: identified modes vs the tuned and nominal models' "
                 "poles at the goal")
    return save(fig, Path(path))


def write_report(ident: Identification, out_dir) -> list[Path]:
    """report.md, report.json and poles.png in ``out_dir`` (created), each written atomically."""
    import json

    from bringup_scripts.files import write_text_atomic
    from pkm_msgs_py.json_values import finite_or_none, json_default

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"{out}: cannot create the report folder: {exc.strerror or exc}") from None
    md = write_text_atomic(out / "report.md", report_markdown(ident))
    doc = finite_or_none(json.loads(json.dumps(ident.to_dict(), default=json_default)))
    js = write_text_atomic(out / "report.json", json.dumps(doc, indent=1))
    png = plot_poles(ident, out / "poles.png")
    return [md, js, png]
