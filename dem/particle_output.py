"""Particle output for ParaView and other VTK readers: the particles, the contact network and the
walls of a DEM scene as a series of VTU files written through meshio, listed in a ParaView
collection (``.pvd``) with their times.

For a base name ``OUT`` (``multisinter run SCENE -o OUT.nc`` uses ``OUT``) the files are::

    OUT_particles.pvd                   the collection: every frame, three parts each, with its time
    OUT_particles/particles_NNNNN.vtu   particle centres (vertex cells) and their point data
    OUT_particles/contacts_NNNNN.vtu    one line cell per contact, from centre i to centre j
    OUT_particles/walls_NNNNN.vtu       the die wall and punches (or the periodic cell, as lines)

``NNNNN`` is the frame number: 0 is the state before the first record, ``k`` the ``k``-th record of
the scene's dataset (``every`` = N writes records N, 2N, ... and always the last one). Every file is
written atomically (:func:`dem.atomic.write_atomic`) and the collection is rewritten after each
frame, so an interrupted run leaves a valid series of the frames written so far.

Particles (point data): ``id``, ``radius`` [m] (current, with thermal expansion and mass
conservation growth), ``velocity`` [m/s] (simulated time; divide by the time scaling for process
time), ``contacts`` (contacts with other particles), ``kv_contacts``, ``sintering_contacts``,
``bonded_contacts``, ``capped_contacts`` (the contact states of :mod:`dem.sintering`: 0
Kelvin-Voigt,
1 sintering, 2 bonded, 3 at the neck cap with ``neck_cap = "stop"``) and ``neck_radius`` [m] (mean
neck radius of its contacts with a neck, 0 without).

Contacts (cell data of the lines): ``normal_force`` [N] (compression positive), ``force`` [N] (on
particle j), ``neck_radius`` [m], ``state`` (as above), ``overlap`` (overlap / r_eff; negative for a
bonded contact stretched open), ``particle_i``, ``particle_j``. A contact is a listed pair that
overlaps or carries a neck. In a periodic cell the line runs from centre i to the nearest image of
centre j, so lines across the cell boundary stick out of the cell.

Walls (cell data): ``wall`` (index into the simulation's walls: for the die 0 bottom punch, 1 top
punch, 2 die wall) and ``force`` [N] (the force of the particles on that wall).

In ParaView: open ``OUT_particles.pvd``, select the particles block (Extract Block), apply the
Glyph filter with glyph type Sphere, scale array ``radius``, scale factor 2 (the sphere glyph has
unit diameter) and colour by ``neck_radius`` or ``bonded_contacts``; the contacts block can be
coloured by ``normal_force`` (Tube filter for thickness).
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from . import kernels as K
from .atomic import write_atomic

__all__ = ["ParticleOutput", "FORMATS", "frame_arrays"]

FORMATS = ("vtu",)  # meshio's XML unstructured grid: particles as vertices, contacts as lines
PARTS = ("particles", "contacts", "walls")
CYLINDER_SEGMENTS = 64  # facets of the drawn die wall and punches
_FRAME = re.compile(r"^(particles|contacts|walls)_(\d{5,})\.vtu$")


class ParticleOutput:
    """Writes the frames of one run: :meth:`begin` once (the state before the first record), then
    :meth:`record` at every record of the scene.

    Parameters
    ----------
    base : path
        ``OUT``: the collection is ``OUT_particles.pvd``, the frames go to ``OUT_particles/``. The
        folder of ``OUT`` must exist.
    every : int
        write every ``every``-th record (and always the last one); 1 (default) writes all.
    fmt : str
        ``"vtu"`` (the only format: :data:`FORMATS`).
    """

    def __init__(self, base, every: int = 1, fmt: str = "vtu"):
        if fmt not in FORMATS:
            raise ValueError(
                f"output.particles must be one of {', '.join(map(repr, FORMATS))} "
                f"(VTU through meshio), got {fmt!r}"
            )
        if isinstance(every, bool) or int(every) != every or every < 1:
            raise ValueError(f"output.every must be a whole number >= 1, got {every!r}")
        base = Path(base)
        if not base.parent.is_dir():
            raise ValueError(f"particle output {base}: the folder {base.parent} does not exist")
        self.every = int(every)
        self.fmt = fmt
        self.pvd = base.parent / f"{base.name}_particles.pvd"
        self.folder = base.parent / f"{base.name}_particles"
        if self.folder.exists() and not self.folder.is_dir():
            raise ValueError(
                f"particle output: {self.folder} is a file, not the folder of the frames (move it)"
            )
        if self.pvd.is_dir():
            raise ValueError(
                f"particle output: {self.pvd} is a folder, not the collection file (move it)"
            )
        self.entries: list[tuple[int, float]] = []  # (frame, time) in the collection
        self.written = 0

    # -- the run's calls ------------------------------------------------------------------------
    def begin(self, sim, time: float, resume_at: int | None = None):
        """Start the series: frame 0 (the state at ``time``), after removing the frames of an
        earlier run in the folder. With ``resume_at = k`` (a run resumed from a checkpoint after
        ``k`` records) the frames up to ``k`` already written are kept and nothing is written
        now."""
        self.folder.mkdir(exist_ok=True)
        if resume_at is not None:
            self.entries = [(f, t) for f, t in self._read_collection() if f <= resume_at]
            keep = {f for f, _ in self.entries}
            self._remove_frames(lambda f: f not in keep)
            self._write_collection()
            return
        self.entries = []
        self._remove_frames(lambda f: True)
        self._write_frame(sim, time, 0)

    def record(self, sim, time: float, index: int, last: bool = False):
        """The ``index``-th record (1 for the first) at ``time``; written if ``index`` is a multiple
        of ``every`` or ``last``."""
        if index % self.every == 0 or last:
            self._write_frame(sim, time, int(index))

    # -- files ----------------------------------------------------------------------------------
    def frame_path(self, part: str, frame: int) -> Path:
        return self.folder / f"{part}_{frame:05d}.vtu"

    def _write_frame(self, sim, time, frame):
        import meshio  # start-up time (about 0.4 s): only a run that writes frames needs it

        for part, (points, cells, point_data, cell_data) in frame_arrays(sim).items():
            mesh = meshio.Mesh(points, cells, point_data=point_data, cell_data=cell_data)
            write_atomic(
                self.frame_path(part, frame), lambda tmp: meshio.write(tmp, mesh, file_format="vtu")
            )
        self.entries = [(f, t) for f, t in self.entries if f != frame] + [(frame, float(time))]
        self.written += 1
        self._write_collection()

    def _write_collection(self):
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        coll = ET.SubElement(root, "Collection")
        rel = self.folder.name
        for frame, t in sorted(self.entries):
            for p, part in enumerate(PARTS):
                ET.SubElement(
                    coll,
                    "DataSet",
                    timestep=repr(float(t)),
                    group="",
                    part=str(p),
                    name=part,
                    file=f"{rel}/{part}_{frame:05d}.vtu",
                )
        ET.indent(root)
        text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
        write_atomic(self.pvd, lambda tmp: Path(tmp).write_text(text))

    def _read_collection(self) -> list[tuple[int, float]]:
        if not self.pvd.is_file():
            return []
        out = {}
        for ds in ET.parse(self.pvd).getroot().iter("DataSet"):
            m = _FRAME.match(os.path.basename(ds.get("file", "")))
            if m and (self.folder / m.group(0)).is_file():
                out[int(m.group(2))] = float(ds.get("timestep"))
        return sorted(out.items())

    def _remove_frames(self, which):
        for f in self.folder.iterdir():
            m = _FRAME.match(f.name)
            if m and which(int(m.group(2))):
                f.unlink()


# ------------------------------------------------------------------------------------------------
# the arrays of one frame
# ------------------------------------------------------------------------------------------------
def frame_arrays(sim) -> dict:
    """``{part: (points, cells, point_data, cell_data)}`` of the simulation's current state, in
    meshio's form (cells a list of ``(type, connectivity)``; cell data one array per cell block)."""
    return {"particles": _particles(sim), "contacts": _contacts(sim), "walls": _walls(sim)}


def _contact_selection(sim):
    """Indices of the listed pairs that are contacts (overlap, or a neck), their states and
    necks."""
    state, _, _, a = sim.contact_state()
    overlap = sim.pair_overlaps()
    c = np.flatnonzero((overlap > 0) | (state > 0.5))
    return c, state[c].astype(np.int32), a[c], overlap[c]


def _particles(sim):
    n = len(sim.radius)
    c, state, a, _ = _contact_selection(sim)
    i, j = sim.pi[c], sim.pj[c]

    def count(mask):
        return (np.bincount(i[mask], minlength=n) + np.bincount(j[mask], minlength=n)).astype(
            np.int32
        )

    neck = a > 0
    n_neck = count(neck)
    a_sum = np.bincount(i[neck], weights=a[neck], minlength=n) + np.bincount(
        j[neck], weights=a[neck], minlength=n
    )
    point_data = {
        "id": np.arange(n, dtype=np.int32),
        "radius": np.array(sim.radius, dtype=float),
        "velocity": np.array(sim.vel, dtype=float),
        "contacts": count(np.ones(len(c), dtype=bool)),
        "kv_contacts": count(state == 0),
        "sintering_contacts": count(state == 1),
        "bonded_contacts": count(state == 2),
        "capped_contacts": count(state == 3),
        "neck_radius": np.where(n_neck > 0, a_sum / np.maximum(n_neck, 1), 0.0),
    }
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    return np.array(sim.pos, dtype=float), cells, point_data, {}


def _contacts(sim):
    c, state, a, overlap = _contact_selection(sim)
    m = len(c)
    xi = sim.pos[sim.pi[c]]
    l = sim.branch_vectors()[c] if m else np.zeros((0, 3))
    points = np.empty((2 * m, 3))
    points[0::2] = xi
    points[1::2] = xi + l
    F = np.asarray(sim.Fc, dtype=float)[c] if m else np.zeros((0, 3))  # on particle j
    nrm = l / np.maximum(np.linalg.norm(l, axis=1), 1e-300)[:, None]
    cell_data = {
        "normal_force": [np.einsum("ij,ij->i", F, nrm)],
        "force": [F],
        "neck_radius": [np.asarray(a, dtype=float)],
        "state": [state],
        "overlap": [np.asarray(overlap, dtype=float)],
        "particle_i": [sim.pi[c].astype(np.int32)],
        "particle_j": [sim.pj[c].astype(np.int32)],
    }
    cells = [("line", np.arange(2 * m, dtype=np.int64).reshape(-1, 2))]
    return points, cells, {}, cell_data


def _walls(sim):
    """The walls as surfaces: a cylinder as a quad strip between the planes normal to its axis
    (or the height of the box), those planes as discs of its radius, other planes as squares over
    the box; a periodic cell as the twelve edges of its parallelepiped."""
    W = sim.walls
    pts: list[np.ndarray] = []
    blocks: dict[str, list] = {}
    data: dict[str, dict[str, list]] = {}

    drawn: set[int] = set()

    def add(ctype, p, conn, wall):
        """One surface (or wireframe) of points ``p`` and cells ``conn`` of wall ``wall`` (-1: the
        cell)."""
        off = sum(len(q) for q in pts)
        pts.append(np.asarray(p, dtype=float))
        blocks.setdefault(ctype, []).append(np.asarray(conn, dtype=np.int64) + off)
        d = data.setdefault(ctype, {"wall": [], "force": []})
        d["wall"].append(np.full(len(conn), wall, dtype=np.int32))
        f = sim.wforce[wall, :3] if wall >= 0 else np.zeros(3)
        d["force"].append(np.tile(np.asarray(f, dtype=float), (len(conn), 1)))
        drawn.add(wall)

    box = np.asarray(sim.H, dtype=float)
    centre = box.sum(axis=1) / 2.0
    cyl = [w for w in range(len(W.kind)) if W.kind[w] == K.CYLINDER]
    for w in cyl:
        axis = W.normal[w] / np.linalg.norm(W.normal[w])
        caps = [
            v
            for v in range(len(W.kind))
            if W.kind[v] == K.PLANE and abs(abs(W.normal[v] @ axis) - 1) < 1e-9
        ]
        s = sorted(float((W.point[v] - W.point[w]) @ axis) for v in caps)
        lo, hi = (s[0], s[-1]) if len(s) >= 2 else (0.0, float(np.abs(box @ axis).sum()))
        u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v_ = np.cross(axis, u)
        phi = np.linspace(0.0, 2 * math.pi, CYLINDER_SEGMENTS, endpoint=False)
        ring = W.radius[w] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v_)
        k = np.arange(CYLINDER_SEGMENTS)
        quads = np.stack(
            [
                k,
                (k + 1) % CYLINDER_SEGMENTS,
                CYLINDER_SEGMENTS + (k + 1) % CYLINDER_SEGMENTS,
                CYLINDER_SEGMENTS + k,
            ],
            axis=1,
        )
        add(
            "quad",
            np.vstack([W.point[w] + lo * axis + ring, W.point[w] + hi * axis + ring]),
            quads,
            w,
        )
        for v in caps:
            o = W.point[w] + float((W.point[v] - W.point[w]) @ axis) * axis
            fan = np.stack(
                [
                    np.zeros(CYLINDER_SEGMENTS, dtype=np.int64),
                    1 + k,
                    1 + (k + 1) % CYLINDER_SEGMENTS,
                ],
                axis=1,
            )
            add("triangle", np.vstack([o, o + ring]), fan, v)
    for w in range(len(W.kind)):
        if W.kind[w] != K.PLANE or w in drawn:
            continue
        nrm = W.normal[w] / np.linalg.norm(W.normal[w])
        o = centre - float((centre - W.point[w]) @ nrm) * nrm
        u = np.cross(nrm, [1.0, 0.0, 0.0] if abs(nrm[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v_ = np.cross(nrm, u)
        half = 0.5 * float(np.linalg.norm(box, axis=0).max())
        sq = [o + half * (a * u + b * v_) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
        add("quad", sq, [[0, 1, 2, 3]], w)
    if np.any(sim.periodic):
        corners = np.array(
            [box @ np.array([a, b, c], dtype=float) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
        )
        edges = [[a, b] for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        add("line", corners, edges, -1)
    if not pts:
        return (
            np.zeros((0, 3)),
            [("vertex", np.zeros((0, 1), dtype=np.int64))],
            {},
            {"wall": [np.zeros(0, dtype=np.int32)], "force": [np.zeros((0, 3))]},
        )
    cells = [(t, np.vstack(b)) for t, b in blocks.items()]
    cell_data = {
        name: [np.concatenate(data[t][name]) for t, _ in cells] for name in ("wall", "force")
    }
    return np.vstack(pts), cells, {}, cell_data
