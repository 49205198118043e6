"""Time-series recorder for point gauges."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from parsph.io.summary import atomic_path


class GaugeRecorder:
    """Record values of several quantities at several gauges over time.

    Parameters
    ----------
    names : list[str]
        Gauge names (``n_gauges``).
    quantities : list[str]
        Quantity names (``n_quantities``), e.g. ``["h", "eta"]``.
    """

    def __init__(self, names: list[str], quantities: list[str]) -> None:
        self.names = [str(n) for n in names]
        for n in self.names:  # a scene's names are checked (parsph.scene_io): CSV header
            if any(c in ',"' or not c.isprintable() for c in n):
                raise ValueError(
                    f"gauge name {n!r}: a comma, double quote or control character "
                    "would corrupt the gauges.csv header"
                )
        self.quantities = [str(q) for q in quantities]
        self._t: list[float] = []
        self._values: list[np.ndarray] = []

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_gauges, n_quantities)``."""
        return len(self.names), len(self.quantities)

    def __len__(self) -> int:
        return len(self._t)

    def record(self, t: float, values: np.ndarray) -> None:
        """Append one sample.

        Parameters
        ----------
        t : float
            Simulated time [s].
        values : numpy.ndarray
            Shape (n_gauges, n_quantities); NaN where a gauge is dry / undefined.
        """
        arr = np.array(values, dtype=np.float64).reshape(self.shape)
        self._t.append(float(t))
        self._values.append(arr)

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """Return all samples.

        Returns
        -------
        t : numpy.ndarray
            Times, shape (n_t,).
        values : numpy.ndarray
            Values, shape (n_t, n_gauges, n_quantities).
        """
        t = np.array(self._t, dtype=np.float64)
        if self._values:
            return t, np.stack(self._values)
        return t, np.empty((0, *self.shape))

    def running_max(self) -> np.ndarray:
        """Maximum over time ignoring NaN (NaN where a gauge never had a value).

        Returns
        -------
        numpy.ndarray
            Shape (n_gauges, n_quantities).
        """
        _, values = self.history()
        out = np.full(self.shape, np.nan)
        valid = ~np.isnan(values)
        has = valid.any(axis=0)
        out[has] = np.where(valid, values, -np.inf).max(axis=0, initial=-np.inf)[has]
        return out

    def columns(self) -> list[str]:
        """CSV column names: ``t`` then ``{name}_{quantity}`` (gauge-major order)."""
        return ["t"] + [f"{n}_{q}" for n in self.names for q in self.quantities]

    def to_csv(self, path: Path) -> Path:
        """Write the history as CSV (header line, ``%.17g`` floats, NaN as ``nan``).

        Parameters
        ----------
        path : Path
            Output file.

        Returns
        -------
        Path
            The written path.
        """
        t, values = self.history()
        table = np.column_stack([t, values.reshape(len(t), -1)])
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            np.savetxt(
                tmp, table, fmt="%.17g", delimiter=",", header=",".join(self.columns()), comments=""
            )
        return path

    def state(self) -> dict[str, np.ndarray]:
        """Return the recorder state as a dict of arrays (for checkpoints)."""
        t, values = self.history()
        return {
            "names": np.array(self.names, dtype=np.str_),
            "quantities": np.array(self.quantities, dtype=np.str_),
            "t": t,
            "values": values,
        }

    @classmethod
    def from_state(cls, state: dict[str, np.ndarray]) -> GaugeRecorder:
        """Rebuild a recorder from :meth:`state` output.

        Parameters
        ----------
        state : dict[str, numpy.ndarray]
            Keys ``names``, ``quantities``, ``t``, ``values``. Byte strings are decoded.

        Returns
        -------
        GaugeRecorder
            Recorder with the same history.
        """

        def _strs(arr: np.ndarray) -> list[str]:
            return [s.decode() if isinstance(s, bytes) else str(s) for s in np.asarray(arr)]

        rec = cls(_strs(state["names"]), _strs(state["quantities"]))
        values = np.asarray(state["values"], dtype=np.float64).reshape(-1, *rec.shape)
        for t, v in zip(np.asarray(state["t"], dtype=np.float64), values, strict=True):
            rec.record(float(t), v)
        return rec
