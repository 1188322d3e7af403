"""The one writer of ROS 2 params files (YAML): values as text, sections of keys, the file.

A params file is ``/**: ros__parameters: <section>: <key>: <value>`` (every node, any
namespace). Values are written as ROS 2 reads them back: floats by ``repr`` (exact; 1e-05 as
1.0e-05, which YAML 1.1 reads as a number), the infinities as ``.inf``, booleans
``true``/``false``, lists in flow style, strings quoted where YAML would read them as
something else. ``pkm up``'s ``-p key:=value`` overrides, the tuned file of ``pkm identify``,
a robot's file (:func:`robot_params_text`: calibration, campaigns, the in-process graph,
the tests) are written here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

__all__ = ["yaml_value", "section_lines", "params_text", "robot_sections", "robot_params_text"]


def yaml_value(v, sep: str = ", ") -> str:
    """One value as YAML text (lists in flow style, items joined by ``sep``)."""
    if isinstance(v, (list, tuple)):
        return "[" + sep.join(yaml_value(x, sep) for x in v) + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) or type(v).__name__.startswith("float"):
        v = float(v)
        if not math.isfinite(v):
            return ".nan" if v != v else ".inf" if v > 0 else "-.inf"
        text = repr(v)
        # YAML 1.1 (PyYAML) reads 1e-05 as a string: a float needs its dot
        return text.replace("e", ".0e") if "e" in text and "." not in text else text
    if isinstance(v, str):
        import yaml

        return yaml.safe_dump(v, default_flow_style=True).splitlines()[0]
    if type(v).__name__.startswith(("int", "uint")):
        return str(int(v))
    return str(v)


def section_lines(name: str, body: Mapping, indent: int = 4,
                  notes: Mapping[str, str] | None = None, note_column: int = 44) -> list[str]:
    """``name:`` and its keys, nested mappings indented further; ``notes`` (key -> text) adds a
    comment after a key's value, at ``note_column``."""
    pad = " " * indent
    out = [f"{pad}{name}:"]
    for key, v in body.items():
        if isinstance(v, Mapping):
            out += section_lines(str(key), v, indent + 2)
            continue
        text = f"{pad}  {key}: {yaml_value(v)}"
        note = (notes or {}).get(key)
        out.append(f"{text:{note_column}s} # {note}" if note is not None else text)
    return out


def params_text(sections: Mapping[str, Mapping], header: Iterable[str] = (),
                notes: Mapping[str, Mapping[str, str]] | None = None,
                after: Sequence[str] = ()) -> str:
    """A params file: ``header`` comment lines (without '# '), the sections (``notes``: per
    section, per key, a comment), then ``after`` (lines already formatted)."""
    lines = [f"# {h}" if h else "#" for h in header] + ["/**:", "  ros__parameters:"]
    for name, body in sections.items():
        lines += section_lines(name, body, notes=(notes or {}).get(name))
    return "\n".join(lines + list(after)) + "\n"


def robot_sections(robot, sensor=None) -> dict[str, dict]:
    """The sections of ``robot``'s params file (robot, control, limits: its ``to_flat()``, a
    dotted key ``section.key`` under its section) and, if given, its joint sensors' (``sensor``:
    pkm_plant.sensor.SensorSettings ``to_flat()``)."""
    sections: dict[str, dict] = {}
    for key, v in robot.to_flat().items():
        section, short = key.split(".", 1)
        sections.setdefault(section, {})[short] = v
    if sensor is not None:
        sections["sensor"] = {k.split(".", 1)[1]: v for k, v in sensor.to_flat().items()}
    return sections


def robot_params_text(robot, sensor=None) -> str:
    """``robot`` (and ``sensor``) as a ROS 2 params file that reads back exactly
    (pkm_msgs_py.robot.load_params_file, pkm_plant.sensor.load_sensor_settings)."""
    return params_text(robot_sections(robot, sensor))
