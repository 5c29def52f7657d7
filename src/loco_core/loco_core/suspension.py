"""Locomotive suspension as force elements, and the matrices of (3.2) assembled from them.

Appendix A.2 (vertical K, C) is missing from the seed and A.3 (pitch) is
garbled, so the matrices are not typed in: each spring/damper of (3.7), (3.14),
(3.15) is written once as a force element

    F = k (d . q) + c (d . dq/dt)

with its deflection vector d, and with the coefficient it carries into the
right-hand side of each equation of motion (3.6), (3.13), (3.19). Moving those
terms to the left of M q'' + C q' + K q = f gives K = -sum(load (x) d) k and
C likewise. Appendix A.1 (longitudinal) and A.4 (rotational) are reproduced
exactly by this (tests compare them), and the vertical/pitch rows are tested
against the force equations evaluated directly.

Coordinates (3.28): x positive forward, z positive down, pitch angles positive
nose-up (the signs of (3.14), (3.15) and (3.19) fix this).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from loco_core import AXLES
from loco_core.params import LocoParameters
from loco_core.wheelset import wheelset_matrices

LONGITUDINAL = ("x_V", "x_B1", "x_W11", "x_W12", "x_B2", "x_W21", "x_W22")
VERTICAL_PITCH = ("z_V", "z_B1", "z_B2", "theta_V", "theta_B1", "theta_B2")
ROTATIONAL = tuple(f"{angle}{axle}" for axle in AXLES for angle in ("theta_L", "theta_R", "theta_G", "theta_M"))
COORDINATES = LONGITUDINAL + VERTICAL_PITCH + ROTATIONAL
"""The locomotive's 29 displacements q of (3.28), in order."""

INDEX = {name: i for i, name in enumerate(COORDINATES)}


@dataclass(frozen=True)
class ForceElement:
    """A linear spring/damper: F = k d.q + c d.q'; `loads` maps equation -> coefficient of F on its RHS."""

    name: str
    k: float
    c: float
    deflection: dict[str, float]
    loads: dict[str, float]


def _front_sign(j: int) -> float:
    """+1 for the front wheelset/spring of a bogie (j = 1), -1 for the rear: the upper sign of (3.14), (3.15)."""
    return 1.0 if j == 1 else -1.0


def suspension_elements(params: LocoParameters) -> list[ForceElement]:
    """Traction rods (3.7a), primary longitudinal (3.7b), primary vertical (3.14), secondary (3.15)."""
    k, c, g = params.stiffness, params.damping, params.geometry
    l_v = {"11": g.L_V11, "12": g.L_V12, "21": g.L_V21, "22": g.L_V22}
    elements: list[ForceElement] = []
    for i in (1, 2):
        bogie_sign = 1.0 if i == 1 else -1.0  # L_V terms: minus for the front bogie in (3.15)
        elements.append(
            ForceElement(
                f"F_T{i}",
                k.k_T,
                c.c_T,
                {f"x_B{i}": 1.0, "x_V": -1.0},
                {"x_V": 1.0, f"x_B{i}": -1.0, "theta_V": g.H_VT, f"theta_B{i}": g.H_BT},
            )
        )
        for j in (1, 2):
            s = _front_sign(j)
            ij = f"{i}{j}"
            elements.append(
                ForceElement(
                    f"F_PX{ij}",
                    k.k_PX,
                    0.0,
                    {f"x_W{ij}": 1.0, f"x_B{i}": -1.0},
                    {f"x_B{i}": 1.0, f"x_W{ij}": -1.0, f"theta_B{i}": g.H_P},
                )
            )
            elements.append(
                ForceElement(
                    f"F_P{ij}",
                    k.k_P,
                    c.c_P,
                    {f"z_B{i}": 1.0, f"theta_B{i}": -s * g.L_P},
                    {f"z_B{i}": -1.0, f"theta_B{i}": s * g.L_P},
                )
            )
            elements.append(
                ForceElement(
                    f"F_S{ij}",
                    k.k_S,
                    c.c_S,
                    {"z_V": 1.0, f"z_B{i}": -1.0, "theta_V": -bogie_sign * l_v[ij], f"theta_B{i}": s * g.L_S},
                    {"z_V": -1.0, f"z_B{i}": 1.0, "theta_V": bogie_sign * l_v[ij], f"theta_B{i}": -s * g.L_S},
                )
            )
    return elements


def assemble(elements: list[ForceElement], coordinates: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """K and C over `coordinates` (rows = equations of the same names).

    Deflection terms on coordinates not listed are taken as zero; loads on
    equations not listed are dropped.
    """
    index = {name: i for i, name in enumerate(coordinates)}
    n = len(coordinates)
    K = np.zeros((n, n))
    C = np.zeros((n, n))
    for e in elements:
        d = np.zeros(n)
        for name, coefficient in e.deflection.items():
            if name in index:
                d[index[name]] = coefficient
        for row, coefficient in e.loads.items():
            if row in index:
                K[index[row]] -= coefficient * e.k * d
                C[index[row]] -= coefficient * e.c * d
    return K, C


def deflection_rows(elements: list[ForceElement], coordinates: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(Kf, Cf) with one row per element so that the element forces are Kf q + Cf q'."""
    index = {name: i for i, name in enumerate(coordinates)}
    Kf = np.zeros((len(elements), len(coordinates)))
    Cf = np.zeros_like(Kf)
    for r, e in enumerate(elements):
        for name, coefficient in e.deflection.items():
            if name in index:
                Kf[r, index[name]] = e.k * coefficient
                Cf[r, index[name]] = e.c * coefficient
    return Kf, Cf


def primary_vertical_elements(params: LocoParameters) -> list[ForceElement]:
    """F_P11, F_P12, F_P21, F_P22 (3.14), in axle order: they carry the normal forces (3.44)."""
    by_name = {e.name: e for e in suspension_elements(params)}
    return [by_name[f"F_P{axle}"] for axle in AXLES]


def mass_vector(params: LocoParameters) -> np.ndarray:
    """The diagonal of M_q (3.9), (3.18), (3.21), (3.26) over COORDINATES."""
    m, i = params.masses, params.inertias
    rot = np.diag(wheelset_matrices(params).M)
    return np.concatenate(
        [
            [m.m_V, m.m_B1, m.m_W, m.m_W, m.m_B2, m.m_W, m.m_W],
            [m.m_V, m.m_B1, m.m_B2, i.I_V, i.I_B1, i.I_B2],
            np.tile(rot, 4),
        ]
    )


def locomotive_matrices(params: LocoParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M_q, C_q, K_q of (3.29) over the 29 COORDINATES."""
    K, C = assemble(suspension_elements(params), COORDINATES)
    w = wheelset_matrices(params)
    for axle in AXLES:
        block = slice(INDEX[f"theta_L{axle}"], INDEX[f"theta_L{axle}"] + 4)
        K[block, block] += w.K
        C[block, block] += w.C
    return np.diag(mass_vector(params)), C, K
