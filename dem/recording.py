"""The dataset recorder: each recorded variable declared once, its values collected per record.

A driver declares its variables (name, dims, units, long_name) before the run, appends one value
per variable at every record and builds the ``xarray.Dataset`` at the end::

    rec = Recorder()
    rec.coordinate("t", "time", "s", "physical time")
    rec.variable("T", "temperature", "K", "prescribed temperature")
    ...
    rec.append(t=t, T=T)
    ds = rec.dataset(attrs=attrs)

Values are kept as plain lists under short keys (a driver's checkpoint stores them by those keys)
and become arrays only in :meth:`Recorder.dataset`, with ``np.asarray`` or the declared dtype.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import xarray as xr

__all__ = ["Recorder", "variable"]


def variable(dims, data, units, long_name):
    """One dataset entry ``(dims, array, {"units", "long_name"})`` for ``xr.Dataset``."""
    return (dims, np.asarray(data), {"units": units, "long_name": long_name})


@dataclass
class _Declared:
    name: str
    dims: tuple
    units: str
    long_name: str
    key: str | None = None  # the column it is built from (None: computed)
    dtype: Any = None
    shape: tuple | None = None  # the shape of one record's value (reshape of the stacked column)
    compute: Callable | None = None  # f(recorder) -> data, for a variable derived from columns
    attrs: dict = field(default_factory=dict)

    def data(self, rec):
        if self.compute is not None:
            return self.compute(rec)
        vals = rec.columns[self.key]
        a = np.asarray(vals) if self.dtype is None else np.asarray(vals, dtype=self.dtype)
        return a if self.shape is None else a.reshape((-1,) + tuple(self.shape))


class Recorder:
    """Columns of recorded values and the declaration of the dataset built from them.

    Parameters
    ----------
    columns : sequence of str
        Column keys in the order they are stored (e.g. in a checkpoint); declarations add the
        missing ones.
    dim : str
        The record dimension (``"time"``).
    """

    def __init__(self, columns=(), dim="time"):
        self.dim = dim
        self.columns: dict[str, list] = {k: [] for k in columns}
        self._vars: list[_Declared] = []
        self._coords: list[_Declared] = []

    def _column(self, key):
        if key is not None:
            self.columns.setdefault(key, [])

    def coordinate(self, key, name, units, long_name):
        """The record coordinate ``name`` (dims ``(dim,)``), built from column ``key``."""
        self._coords.append(_Declared(name, (self.dim,), units, long_name, key))
        self._column(key)

    def variable(
        self, key, name, units, long_name, *, dims=None, dtype=None, shape=None, attrs=None
    ):
        """A data variable ``name`` built from column ``key`` (one value per record).

        ``dims``: default ``(dim,)``; ``dtype``: the array's dtype (default ``np.asarray``'s);
        ``shape``: the shape of one value (the stacked column is reshaped to ``(-1, *shape)``, so
        that an empty column has the right rank); ``attrs``: further attributes, stored between
        ``units`` and ``long_name``.
        """
        self._vars.append(
            _Declared(
                name,
                tuple(dims or (self.dim,)),
                units,
                long_name,
                key,
                dtype,
                shape,
                attrs=dict(attrs or {}),
            )
        )
        self._column(key)

    def derived(self, name, units, long_name, compute, *, dims=None):
        """A data variable ``name`` computed from the columns at the end: ``compute(recorder)``."""
        self._vars.append(
            _Declared(name, tuple(dims or (self.dim,)), units, long_name, compute=compute)
        )

    def append(self, **values):
        """One record: a value for every given column."""
        for k, v in values.items():
            self.columns[k].append(v)

    def __getitem__(self, key):
        return self.columns[key]

    def __len__(self):
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def dataset(self, *, coords=None, attrs=None) -> xr.Dataset:
        """The Dataset: the declared variables in declaration order, the record coordinate and
        ``coords`` (further coordinates), ``attrs``."""
        data_vars = {}
        for v in self._vars:
            a = {"units": v.units, "long_name": v.long_name}
            if v.attrs:
                a = {"units": v.units, **v.attrs, "long_name": v.long_name}
            data_vars[v.name] = (v.dims, v.data(self), a)
        cs = {
            c.name: (c.dims, c.data(self), {"units": c.units, "long_name": c.long_name})
            for c in self._coords
        }
        return xr.Dataset(data_vars, coords=cs | dict(coords or {}), attrs=attrs)
