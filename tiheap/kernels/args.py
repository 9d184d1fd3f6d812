"""The kernel arguments derived from `Params`, computed in one place.

Scalars reach the kernels as float32 kernel arguments, rounded to nearest
from float64; derived numbers (tan^2(theta_c), the squared stop slope, beta,
3 beta, eta * avalanche_dt) are formed in float64 first. `KernelArgs` holds each as
the float32 a kernel sees, so passing it gives the same bits as passing the
float64 number (float32 -> float64 -> float32 is exact). The tests' NumPy
reference model computes with the same object. Imports no Taichi.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

F = np.float32


@dataclass(frozen=True)
class KernelArgs:
    """What the kernels receive of a run's parameters (docs/model.md for each)."""

    L: int
    seed: int
    nbar: np.float32
    delta: np.float32
    gamma: np.float32
    xi: np.float32
    n0sq: np.float32
    n1sq: np.float32
    nu: np.float32
    dt: np.float32
    dt3: np.float32  # dt / 3 (float32 division): RK4's nested coefficient, formed on the host
    sc2: np.float32  # tan^2(theta_c): faces steeper than this carry flux
    stop2: np.float32  # (tan(theta_c) (1 + cutoff))^2
    beta: np.float32
    beta3: np.float32  # 3 beta: the flux's diffusivity along the slope is eta (3 beta s^2 - 1)
    edt: np.float32  # eta * avalanche_dt
    max_sweeps: int
    max_steps: int  # RK4 steps in max_flight_time
    # Model options (Params.hop_rounding, Params.launch_hops); the defaults are
    # MODEL.md's reading. The kernels read them from State fields that
    # `tiheap.simulation.advance` sets (State.set_options), not as arguments.
    hop_nearest: bool = False  # hop offsets rounded to the nearest site, not truncated
    launch_hops: bool = True  # the launch redistributes grains

    @classmethod
    def of(cls, p) -> KernelArgs:
        """The arguments of `p` (a `tiheap.params.Params`)."""
        return cls(
            L=p.L, seed=p.seed, nbar=F(p.nbar), delta=F(p.delta), gamma=F(p.gamma),
            xi=F(p.xi), n0sq=F(p.n0sq), n1sq=F(p.n1sq), nu=F(p.nu), dt=F(p.dt),
            dt3=F(p.dt) / F(3.0),
            sc2=F(p.slope_c**2), stop2=F(p.slope_stop**2), beta=F(p.beta), beta3=F(3.0 * p.beta),
            edt=F(p.eta * p.avalanche_dt), max_sweeps=p.max_sweeps,
            max_steps=math.ceil(p.max_flight_time / p.dt),
            hop_nearest=p.hop_rounding == "nearest", launch_hops=p.launch_hops,
        )

    @property
    def launch(self) -> tuple[np.float32, ...]:
        """(xi, n0sq, n1sq): the scalars of `flight.launch`, in its order."""
        return (self.xi, self.n0sq, self.n1sq)

    @property
    def step(self) -> tuple[np.float32, ...]:
        """(dt, dt3, nu, xi, n0sq, n1sq): the scalars of the flight step kernels, in their order."""
        return (self.dt, self.dt3, self.nu, self.xi, self.n0sq, self.n1sq)

    @property
    def avalanche(self) -> tuple[np.float32, ...]:
        """(sc2, stop2, beta, beta3, edt): the scalars of the avalanche sweep kernels, in
        their order."""
        return (self.sc2, self.stop2, self.beta, self.beta3, self.edt)
