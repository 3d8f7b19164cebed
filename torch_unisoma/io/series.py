r"""Time series of one solid, in the forms FE codes write them.

``read_frames(spec, folder)`` returns one :class:`~torch_unisoma.io.solids.SolidMesh`
per frame, in time order, from any of:

- a file-name pattern with a ``{frame}`` field (``'plate_{frame:03d}.vtu'``):
  every matching file, ordered by its frame number;
- a ParaView collection ``.pvd``: its ``DataSet`` entries ordered by
  ``timestep`` (with ``block``, the entries whose ``part`` or ``name`` is it);
- an XDMF ``TimeSeries`` (``.xdmf`` / ``.xmf``, through meshio; HDF5 data needs
  the ``io`` extra's h5py);
- an Exodus II file (``.e``, ``.exo``, ``.ex2``; :mod:`torch_unisoma.io.exodus`, the
  ``io`` extra's netCDF4): every time step; with ``block``, the element blocks of that
  name or id (a list for several);
- a multiblock ``.vtm``: with ``block``, the block of that name (one frame);
  without, its blocks in order are the frames;
- any other single mesh file: one frame.

Entries of a ``.pvd`` may themselves be ``.vtm`` files; ``block`` then picks
the solid in each.
"""
from __future__ import annotations

import glob
import math
import os
import re
import warnings
import xml.etree.ElementTree as ET
from typing import Optional, Sequence

import numpy as np

from .exodus import is_exodus
from .solids import SolidMesh, check_finite_points, exodus_frames, read_mesh

__all__ = ["read_frames", "frame_pattern_files", "frame_numbers"]

_FIELD = re.compile(r"\{frame(?::[^}]*)?\}")


def frame_pattern_files(pattern: str, folder: str) -> list[str]:
    r"""The files matching a ``{frame}`` pattern under ``folder``, ordered by frame number."""
    return [p for _, p in _numbered_files(pattern, folder)]


def frame_numbers(spec: str, folder: str, count: int) -> list[int]:
    r"""The numbers of the ``count`` frames :func:`read_frames` gives for ``spec``: those in
    the file names for a ``{frame}`` pattern, else their positions (0, 1, ...): a ``.pvd``,
    XDMF or Exodus series is counted from 0 in time order."""
    if _FIELD.search(spec):
        numbers = [n for n, _ in _numbered_files(spec, folder)]
        if len(numbers) == count:
            return numbers
    return list(range(count))


def _warn_if_frames_missing(numbers: list[int], pattern: str, folder: str, what: str) -> None:
    """Frames are taken in order as equal time steps; a hole in an even numbering is most
    likely a file that went missing, which would silently join two steps into one."""
    steps = [b - a for a, b in zip(numbers, numbers[1:])]
    if len(steps) < 2 or len(set(steps)) == 1:
        return
    stride = math.gcd(*steps)
    missing = sorted(set(range(numbers[0], numbers[-1] + 1, stride)) - set(numbers))
    shown = ", ".join(map(str, missing[:8])) + (", ..." if len(missing) > 8 else "")
    warnings.warn(f"{what}: {os.path.join(folder, pattern)!r}: frames {numbers[0]}..{numbers[-1]} are not "
                  f"evenly numbered; {shown} missing? The {len(numbers)} files found are taken in order as "
                  f"consecutive frames", UserWarning, stacklevel=3)


def _numbered_files(pattern: str, folder: str) -> list[tuple[int, str]]:
    pieces = _FIELD.split(pattern)
    wildcard = "*".join(glob.escape(p) for p in pieces)
    regex = re.compile("^" + r"(\d+)".join(re.escape(p) for p in pieces) + "$")
    found = []
    for path in glob.glob(os.path.join(folder, wildcard)):
        match = regex.match(os.path.relpath(path, folder).replace(os.sep, "/"))
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def _xml(path: str, what: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except (ET.ParseError, OSError) as error:
        raise ValueError(f"{what}: {path!r} is not readable XML: {error}") from None


def _vtm_blocks(path: str, what: str) -> list[tuple[str, str]]:
    r"""(name, file) of every data set of a ``.vtm``, nested blocks flattened in document order."""
    root = _xml(path, what)
    folder = os.path.dirname(path)
    out = []
    for node in root.iter("DataSet"):
        if node.get("file"):
            out.append((node.get("name", ""), os.path.join(folder, node.get("file"))))
    if not out:
        raise ValueError(f"{what}: {path!r} lists no DataSet files")
    return out


def _pick_block(path: str, block: str, what: str) -> str:
    blocks = _vtm_blocks(path, what)
    for name, file in blocks:
        if name == block:
            return file
    raise ValueError(f"{what}: {path!r} has no block {block!r} (blocks: {[n for n, _ in blocks]})")


def _read_one(path: str, block: Optional[str], what: str, instance: Optional[str]) -> SolidMesh:
    if path.lower().endswith(".vtm"):
        if block is None:
            raise ValueError(f"{what}: {path!r} is a multiblock file inside a series: name its block")
        path = _pick_block(path, block, what)
    return read_mesh(path, what, instance)


def _pvd(path: str, block: Optional[str], what: str, instance: Optional[str]) -> list[SolidMesh]:
    root = _xml(path, what)
    folder = os.path.dirname(path)
    entries = []
    for node in root.iter("DataSet"):
        if block is not None and block not in (node.get("part"), node.get("name")) \
                and not node.get("file", "").lower().endswith(".vtm"):
            continue
        try:
            step = float(node.get("timestep", len(entries)))
        except ValueError:
            raise ValueError(f"{what}: {path!r}: timestep {node.get('timestep')!r} is not a number") from None
        entries.append((step, len(entries), os.path.join(folder, node.get("file", ""))))
    if not entries:
        raise ValueError(f"{what}: {path!r} lists no DataSet" + (f" for block {block!r}" if block else ""))
    return [_read_one(file, block, what, instance) for _, _, file in sorted(entries)]


def _xdmf(path: str, what: str) -> list[SolidMesh]:
    import meshio

    with open(path, errors="replace") as f:
        text = f.read()
    if 'CollectionType="Temporal"' not in text and "CollectionType='Temporal'" not in text:
        return [read_mesh(path, what)]
    try:
        with meshio.xdmf.TimeSeriesReader(path) as reader:
            points, cells = reader.read_points_cells()
            frames = []
            for k in range(reader.num_steps):
                _, point_data, cell_data = reader.read_data(k)
                frames.append((point_data, cell_data))
    except ImportError as error:
        raise ImportError(f"{what}: {path!r} needs h5py: pip install 'torch_unisoma[io]' ({error})") from None
    except SystemExit:
        raise ValueError(f"{what}: meshio cannot read the XDMF time series {path!r}") from None
    except Exception as error:
        raise ValueError(f"{what}: meshio cannot read the XDMF time series {path!r}: {error}") from None
    points = np.asarray(points, dtype=np.float64)
    if points.shape[1] == 2:
        points = np.concatenate([points, np.zeros((len(points), 1))], axis=1)
    blocks = [(c.type, np.asarray(c.data, dtype=np.int64)) for c in cells]
    used = (np.unique(np.concatenate([c.reshape(-1) for _, c in blocks])) if blocks else np.arange(len(points)))
    check_finite_points(points[used], path, what)      # as read_mesh checks every other reader's points
    return [SolidMesh(path, points, blocks, dict(pd), dict(cd), used.astype(np.int64)) for pd, cd in frames]


def read_frames(spec: str, folder: str, what: str = "read_frames", block: Optional[str] = None,
                instance: Optional[str] = None, fields: Optional[Sequence[str]] = None) -> list[SolidMesh]:
    r"""Every frame of ``spec`` (relative to ``folder``), in time order; see the module
    docstring. ``fields``, where the format lets a reader skip the rest (Exodus), are
    the only fields read."""
    if _FIELD.search(spec):
        numbered = _numbered_files(spec, folder)
        if not numbered:
            raise FileNotFoundError(f"{what}: no file matches {os.path.join(folder, spec)!r}")
        for (n, a), (m, b) in zip(numbered, numbered[1:]):
            if n == m:
                raise ValueError(f"{what}: {os.path.basename(a)!r} and {os.path.basename(b)!r} in {folder!r} "
                                 f"are both frame {n} of {spec!r}")
        _warn_if_frames_missing([n for n, _ in numbered], spec, folder, what)
        return [_read_one(f, block, what, instance) for _, f in numbered]
    path = os.path.join(folder, spec)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{what}: file {path!r} does not exist")
    lower = path.lower()
    if lower.endswith(".pvd"):
        return _pvd(path, block, what, instance)
    if lower.endswith((".xdmf", ".xmf")):
        return _xdmf(path, what)
    if is_exodus(path):
        return exodus_frames(path, what, block=block, fields=fields)
    if lower.endswith(".vtm"):
        if block is not None:
            return [read_mesh(_pick_block(path, block, what), what, instance)]
        return [read_mesh(file, what, instance) for _, file in _vtm_blocks(path, what)]
    return [read_mesh(path, what, instance)]
