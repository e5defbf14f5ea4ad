"""Vehicle parameters of Table 1, in SI units."""

from __future__ import annotations

import dataclasses

from pydantic import ConfigDict, Field
from pydantic.dataclasses import dataclass

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)



@dataclass(frozen=True, config=_STRICT)
class VehicleParameters:
    """Table 1 of the paper, SI units.

    The paper prints C_f and C_r as "kN·m·s⁻¹"; a damper coefficient is a force per velocity, so
    they are N·s/m here (1.0 kN·s/m = 1000 N·s/m). Field names follow the paper's symbols.
    """

    M_wf: float = Field(57.5, gt=0.0, description="front unsprung mass [kg]")
    M_wr: float = Field(75.0, gt=0.0, description="rear unsprung mass [kg]")
    M_B: float = Field(1710.0, gt=0.0, description="sprung (body) mass [kg]")
    I_yy: float = Field(1031.25, gt=0.0, description="body pitch moment of inertia [kg·m²]")
    K_f: float = Field(18_000.0, gt=0.0, description="front suspension stiffness [N/m]")
    C_f: float = Field(1_000.0, ge=0.0, description="front damper coefficient [N·s/m]")
    K_r: float = Field(10_000.0, gt=0.0, description="rear suspension stiffness [N/m]")
    C_r: float = Field(1_000.0, ge=0.0, description="rear damper coefficient [N·s/m]")
    K_T: float = Field(200_000.0, gt=0.0, description="tyre stiffness, front and rear [N/m]")
    W_A: float = Field(1.353, gt=0.0, description="CG to front axle [m]")
    W_B: float = Field(1.337, gt=0.0, description="CG to rear axle [m]")
    h: float = Field(2.0, description="CG height at rest [m] (eq 26)")

    @property
    def wheelbase(self) -> float:
        """L = W_A + W_B, eq (30)."""
        return self.W_A + self.W_B

    def scaled(self, **factors: float) -> VehicleParameters:
        """A copy with the named parameters multiplied by the given factors.

        W_A is special (Section 5): the wheelbase W_A + W_B is fixed, so scaling W_A moves the
        centre of gravity and W_B takes up the difference.
        """
        changes = {name: getattr(self, name) * factor for name, factor in factors.items()}
        if "W_A" in changes and "W_B" not in changes:
            changes["W_B"] = self.wheelbase - changes["W_A"]
        return dataclasses.replace(self, **changes)
