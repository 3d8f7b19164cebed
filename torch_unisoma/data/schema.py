r"""The scene schema: which solids a scene has, which loads move them, which touch."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Sequence

__all__ = ["SceneSchema"]


def _names(field: str, values: Iterable[str]) -> tuple[str, ...]:
    if isinstance(values, str):
        raise ValueError(f"SceneSchema.{field} must be a list of names, got the string {values!r}")
    if isinstance(values, (dict, set)) or not hasattr(values, "__iter__"):
        raise ValueError(f"SceneSchema.{field} must be a list of names, got {values!r}")
    names = tuple(values)
    for name in names:
        if not isinstance(name, str) or not name:
            raise ValueError(f"SceneSchema.{field}: every name must be a non-empty string, got {name!r}")
    return names


@dataclass(frozen=True)
class SceneSchema:
    r"""What one kind of multi-solid scene contains.

    Solids are numbered deformables first, then rigids (the authors' numbering of
    contact pairs). A load belongs to the solid that moves it; a static rigid has
    no load.

    Args:
        deformable (list[str]): names of the deformable solids.
        rigid (list[str], optional): names of the rigid solids. (default: ``[]``)
        loads (list[str], optional): for each load, the name of the solid it comes
            from. (default: ``[]``)
        contacts (list[tuple[str, str]], optional): pairs of solids in contact.
            (default: ``[]``)

    Example:
        >>> SceneSchema(deformable=["plate"], rigid=["indenter"],
        ...             loads=["indenter"], contacts=[("plate", "indenter")])
    """

    deformable: tuple[str, ...]
    rigid: tuple[str, ...] = ()
    loads: tuple[str, ...] = ()
    contacts: tuple[tuple[str, str], ...] = ()

    def __init__(
        self,
        deformable: Sequence[str],
        rigid: Sequence[str] = (),
        loads: Sequence[str] = (),
        contacts: Sequence[Sequence[str]] = (),
    ) -> None:
        object.__setattr__(self, "deformable", _names("deformable", deformable))
        object.__setattr__(self, "rigid", _names("rigid", rigid))
        object.__setattr__(self, "loads", _names("loads", loads))
        if isinstance(contacts, (str, dict, set)) or not hasattr(contacts, "__iter__"):
            raise ValueError(f"SceneSchema.contacts must be a list of pairs of names, got {contacts!r}")
        pairs = []
        for pair in contacts:
            if isinstance(pair, str) or not hasattr(pair, "__iter__"):
                raise ValueError(f"SceneSchema.contacts: each contact is a pair of names, got {pair!r}")
            pair = tuple(pair)
            if len(pair) != 2:
                raise ValueError(f"SceneSchema.contacts: each contact is a pair of names, got {pair!r}")
            pairs.append(pair)
        object.__setattr__(self, "contacts", tuple(pairs))
        self._check()

    def _check(self) -> None:
        if not self.deformable:
            raise ValueError("SceneSchema.deformable: a scene needs at least one deformable solid")
        seen: dict[str, str] = {}
        for kind, names in (("deformable", self.deformable), ("rigid", self.rigid)):
            for name in names:
                if name in seen:
                    raise ValueError(
                        f"SceneSchema: solid name {name!r} appears twice "
                        f"(in {seen[name]} and in {kind}); names must be unique"
                    )
                seen[name] = kind
        for j, name in enumerate(self.loads):
            if name not in seen:
                raise ValueError(
                    f"SceneSchema.loads[{j}]: load comes from unknown solid {name!r}; "
                    f"known solids: {sorted(seen)}"
                )
        unique_pairs: set[frozenset[str]] = set()
        for k, (a, b) in enumerate(self.contacts):
            for name in (a, b):
                if name not in seen:
                    raise ValueError(
                        f"SceneSchema.contacts[{k}]: unknown solid {name!r} in contact "
                        f"({a!r}, {b!r}); known solids: {sorted(seen)}"
                    )
            if a == b:
                raise ValueError(f"SceneSchema.contacts[{k}]: solid {a!r} cannot be in contact with itself")
            key = frozenset((a, b))
            if key in unique_pairs:
                raise ValueError(f"SceneSchema.contacts[{k}]: contact ({a!r}, {b!r}) is listed twice")
            unique_pairs.add(key)

    # Counts and indices --------------------------------------------------------
    @property
    def solids(self) -> tuple[str, ...]:
        """All solid names, deformables first, then rigids."""
        return self.deformable + self.rigid

    @property
    def num_deformable(self) -> int:
        return len(self.deformable)

    @property
    def num_rigid(self) -> int:
        return len(self.rigid)

    @property
    def num_loads(self) -> int:
        return len(self.loads)

    @property
    def num_contacts(self) -> int:
        return len(self.contacts)

    @property
    def node_types(self) -> tuple[str, ...]:
        """The node types a scene of this schema has: ``deformable``, then ``rigid`` and
        ``load`` where the schema has such objects."""
        return tuple(t for t, n in (("deformable", self.num_deformable), ("rigid", self.num_rigid),
                                    ("load", self.num_loads)) if n)

    def num_objects(self, node_type: str) -> int:
        """Objects of ``node_type`` in a scene."""
        return {"deformable": self.num_deformable, "rigid": self.num_rigid, "load": self.num_loads}[node_type]

    @property
    def contact_indices(self) -> tuple[tuple[int, int], ...]:
        """Contact pairs as solid indices (deformables first, then rigids)."""
        index = {name: i for i, name in enumerate(self.solids)}
        return tuple((index[a], index[b]) for a, b in self.contacts)

    @property
    def rigid_in_contact(self) -> tuple[int, ...]:
        """Indices into :attr:`rigid` of the rigids that take part in a contact."""
        touching = {name for pair in self.contacts for name in pair}
        return tuple(i for i, name in enumerate(self.rigid) if name in touching)

    # Serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """A plain dict (lists of strings) that :meth:`from_dict` reads back."""
        return {
            "deformable": list(self.deformable),
            "rigid": list(self.rigid),
            "loads": list(self.loads),
            "contacts": [list(pair) for pair in self.contacts],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SceneSchema":
        unknown = set(d) - {"deformable", "rigid", "loads", "contacts"}
        if unknown:
            raise ValueError(f"SceneSchema.from_dict: unknown keys {sorted(unknown)}")
        if "deformable" not in d:
            raise ValueError("SceneSchema.from_dict: missing key 'deformable'")
        return cls(
            deformable=d["deformable"],
            rigid=d.get("rigid", ()),
            loads=d.get("loads", ()),
            contacts=d.get("contacts", ()),
        )

    def __repr__(self) -> str:
        return (
            f"SceneSchema(deformable={list(self.deformable)}, rigid={list(self.rigid)}, "
            f"loads={list(self.loads)}, contacts={[tuple(p) for p in self.contacts]})"
        )
