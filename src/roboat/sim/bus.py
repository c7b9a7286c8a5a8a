"""The thruster bus of an honest run: commands and echoes by thruster name.

A real platform's controller talks to thrusters, not to a matrix: each thruster
``h<id>_f<k>`` takes a command and echoes the force it applied. :class:`ThrusterBus`
routes a controller's named commands to the plant and returns the echo, and keeps two
things that only the water knows:

* a hull that latched unannounced is simply on the bus (its id is announced once,
  :meth:`take_announced`); where it sits is for the controller to find out;
* a hull that left unannounced stays on the bus (it keeps receiving commands and
  echoing what it applied) but its thrust no longer moves the platform.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .plant import Plant

__all__ = ["ThrusterBus"]


class ThrusterBus:
    """Named thrusters of a plant plus the detached hulls still on the bus.

    Parameters
    ----------
    plant : Plant
        The truth plant (its current platform's thrusters are the attached ones).
    """

    def __init__(self, plant: Plant):
        self.plant = plant
        self._detached: dict[int, tuple[str, ...]] = {}
        self._announced: list[int] = []
        self._route_key: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self._route: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------------ membership
    @property
    def names(self) -> tuple[str, ...]:
        """Every commandable thruster: the platform's, then the detached hulls'."""
        extra = tuple(n for hid in sorted(self._detached) for n in self._detached[hid])
        return self.plant.platform.thruster_names + extra

    @property
    def detached(self) -> tuple[int, ...]:
        """Ids of hulls on the bus that no longer move the platform."""
        return tuple(sorted(self._detached))

    def attach(self, hull_id: int) -> None:
        """A hull latches unannounced: it announces its id (and leaves the detached set)."""
        self._detached.pop(int(hull_id), None)
        self._announced.append(int(hull_id))
        self._route_key = None

    def detach(self, hull_id: int) -> None:
        """A hull leaves unannounced: it stays on the bus (call before the plant changes)."""
        nt = self.plant.platform.hull.n_thrusters
        self._detached[int(hull_id)] = tuple(f"h{int(hull_id)}_f{k + 1}" for k in range(nt))
        self._route_key = None

    def take_announced(self) -> tuple[int, ...]:
        """Hull ids announced since the last call."""
        out, self._announced = tuple(self._announced), []
        return out

    # ------------------------------------------------------------------ routing
    def route(self, names: Sequence[str], forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Named commands -> (plant command in platform order, detached hulls' commands).

        A name that is not on the bus is ignored; a thruster that is not commanded gets 0.
        """
        key = (tuple(names), self.names)
        if key != self._route_key:
            on_bus = {n: i for i, n in enumerate(key[1])}
            src, dst = [], []
            for i, n in enumerate(key[0]):
                j = on_bus.get(n)
                if j is not None:
                    src.append(i)
                    dst.append(j)
            n_plant = self.plant.platform.n_thrusters
            s, d = np.array(src, dtype=int), np.array(dst, dtype=int)
            self._route = (s[d < n_plant], d[d < n_plant], s[d >= n_plant], d[d >= n_plant] - n_plant)
            self._route_key = key
        sp, dp, sd, dd = self._route  # type: ignore[misc]
        f = np.asarray(forces, dtype=float).reshape(-1)
        if f.shape[0] != len(key[0]):
            raise ValueError(f"controller returned {f.shape[0]} forces for its "
                             f"{len(key[0])} thruster names")
        f_plant = np.zeros(self.plant.platform.n_thrusters)
        f_plant[dp] = f[sp]
        f_det = np.zeros(len(key[1]) - self.plant.platform.n_thrusters)
        f_det[dd] = f[sd]
        return f_plant, f_det

    def echo(self, f_plant_applied: np.ndarray, f_detached: np.ndarray) -> np.ndarray:
        """What every thruster of :attr:`names` applied (detached hulls: their clipped
        command, which moves only themselves)."""
        fm = self.plant.platform.hull.f_max
        det = np.clip(np.where(np.isfinite(f_detached), f_detached, 0.0), -fm, fm)
        return np.concatenate([np.asarray(f_plant_applied, dtype=float), det])
