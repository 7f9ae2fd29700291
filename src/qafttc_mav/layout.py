"""Float64 buffers of named slots, declared once (docs/architecture.md, "State buffers").

The compiled kernels read their state and constants from flat float64 buffers, one argument for
all of them instead of dozens. A buffer's slots are declared once, as a :class:`Slots`: its names
give the slot numbers (``ids``, a namedtuple: numba reads a global namedtuple's fields as
compile-time constants, so a kernel writes ``vec(S, LS, ST.gamma)``). A :class:`Layout` gives
each slot its shape for one use (shapes differ between controllers: 20 or 16 tracking states);
its ``table`` is what the kernels read (offset, rows, cols per slot), and :meth:`Layout.new`
allocates a zeroed buffer whose slots start on 64-byte boundaries. :func:`fields` names the
entries of a vector of scalars (a parameter vector) the same way.

The Python objects keep views of a buffer's slots as their attributes, so what a kernel writes
is what they read.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

ALIGN = 8               # float64 entries: every slot starts on a 64-byte boundary


def fields(typename: str, names: str | tuple[str, ...]):
    """A namedtuple instance whose fields are the positions 0, 1, ... of ``names``."""
    names = tuple(names.split()) if isinstance(names, str) else tuple(names)
    return namedtuple(typename, names)(*range(len(names)))


class Slots:
    """The declaration of a buffer: its slots' names, in order; ``ids`` their numbers."""

    def __init__(self, typename: str, names: str | tuple[str, ...]):
        self.ids = fields(typename, names)
        self.names = self.ids._fields

    def layout(self, shapes: dict) -> "Layout":
        """The layout with these shapes (a dict over exactly the declared names; an int is a
        vector's length, () a zero-length slot)."""
        if tuple(shapes) != self.names:
            raise ValueError(f"{type(self.ids).__name__}: shapes for {tuple(shapes)}, declared "
                             f"{self.names}")
        return Layout(self, [(s,) if isinstance(s, int) else tuple(s) for s in shapes.values()])


class Layout:
    """Shapes and 64-byte-aligned offsets of a buffer's slots."""

    def __init__(self, slots: Slots, shapes: list[tuple[int, ...]]):
        self.slots = slots
        self.shapes = shapes
        self.table = np.zeros(3 * len(shapes), dtype=np.int64)
        off = 0
        for i, shape in enumerate(shapes):
            rows, cols = ((shape[0] if shape else 0), 0) if len(shape) <= 1 else shape
            self.table[3 * i:3 * i + 3] = (off, rows, cols)
            off += -(-(rows * max(cols, 1)) // ALIGN) * ALIGN
        self.size = off

    def new(self) -> "Buffer":
        return Buffer(self)


class Buffer:
    """A zeroed float64 buffer of a :class:`Layout`; ``view(name)`` is a slot's array (made once:
    the data never moves)."""

    def __init__(self, layout: Layout):
        self.layout = layout
        raw = np.zeros(layout.size + ALIGN)
        start = (-raw.ctypes.data // 8) % ALIGN        # the first 64-byte-aligned entry
        self.data = raw[start:start + layout.size]
        self._views: dict[str, np.ndarray] = {}

    @property
    def args(self) -> tuple[np.ndarray, np.ndarray]:
        """(data, table): what a kernel takes."""
        return self.data, self.layout.table

    def view(self, name: str) -> np.ndarray:
        v = self._views.get(name)
        if v is None:
            i = self.layout.slots.names.index(name)
            off, rows, cols = (int(x) for x in self.layout.table[3 * i:3 * i + 3])
            v = self.data[off:off + rows] if cols == 0 else \
                self.data[off:off + rows * cols].reshape(rows, cols)
            self._views[name] = v
        return v


@njit(cache=True)
def vec(buf, table, i):
    """Slot ``i`` of a buffer as a vector (in a kernel)."""
    o = table[3 * i]
    return buf[o:o + table[3 * i + 1]]


@njit(cache=True)
def mat(buf, table, i):
    """Slot ``i`` of a buffer as a matrix (in a kernel)."""
    o, r, c = table[3 * i], table[3 * i + 1], table[3 * i + 2]
    return buf[o:o + r * c].reshape((r, c))
