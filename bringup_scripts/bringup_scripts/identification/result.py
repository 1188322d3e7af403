"""What identification gives: the estimate, the tuned robot, the decays' modes, and which
parameters a recording can identify."""

from __future__ import annotations

from dataclasses import dataclass


from pkm_msgs_py.robot import RobotDescription
from bringup_scripts.identification.regressor import PARAMETERS, base_parameters
from bringup_scripts.identification.estimate import Estimate
from bringup_scripts.identification.decays import DecayModes


# ----------------------------------------------------------------------------- the whole job
@dataclass
class Identification:
    """What :func:`identify` found: the estimate, the tuned robot, the decays, the data used."""

    nominal: RobotDescription
    tuned: RobotDescription
    estimate: Estimate
    how: dict
    decays: list[DecayModes]
    cutoff_hz: float | None
    noise_rad: float
    duration_s: float
    sources: list[str]

    def parameter_table(self) -> list[dict]:
        """Rows: physical parameter, nominal, tuned, and the base parameter it comes from."""
        rows = []
        e = self.estimate
        for i, (name, unit) in enumerate(PARAMETERS):
            nom = float(base_parameters(self.nominal)[i])
            rows.append({"name": name, "unit": unit, "nominal": nom, "estimate": float(e.values[i]),
                         "ci95": float(e.ci95[i]),
                         "held_at_zero": name in e.bounded})
        return rows

    def to_dict(self) -> dict:
        phys = {k: {"nominal": getattr(self.nominal, k), "tuned": getattr(self.tuned, k),
                    "how": self.how.get(k)}
                for k in ("m1", "m2", "J1", "J2", "mp", "platform_inertia", "friction_viscous",
                          "friction_coulomb") if hasattr(self.nominal, k)}
        return {"base_parameters": self.estimate.to_dict(), "robot": phys,
                "identifiable": IDENTIFIABLE, "cutoff_hz": self.cutoff_hz,
                "position_noise_rad": self.noise_rad,
                "duration_s": self.duration_s, "sources": self.sources,
                "decays": [d.to_dict() for d in self.decays]}


#: What the recordings determine, in words (docs/identification.md has the derivation).
IDENTIFIABLE = {
    "individually": ["platform_inertia", "friction_viscous (4 joints)", "friction_coulomb (4 joints)"],
    "combinations": ["a_theta = m1 lc1^2 + J1 + (m2 + mp/2) L1^2", "a_phi = m2 lc2^2 + J2 + mp L2^2/2",
                     "k = (m2 lc2 + mp L2/2) L1"],
    "not identifiable": "m1, m2, J1, J2, mp one by one (5 parameters, 3 combinations): the tuned file "
                        "holds the values closest to the nominal ones that reproduce the combinations",
}
