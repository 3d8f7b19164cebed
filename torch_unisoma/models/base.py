r"""What every whole model shares: its schema, its input widths, and one place that
turns its constructor arguments into :meth:`config` (saved with checkpoints, so a
checkpoint rebuilds itself) and into ``__repr__``."""
from __future__ import annotations

from typing import Any, Mapping

from torch import nn

from ..data.schema import SceneSchema
from .inputs import needed_node_types

__all__ = ["SchemaModel"]


class SchemaModel(nn.Module):
    r"""Base of the whole models. A subclass calls :meth:`_set_schema` and lists its
    other constructor arguments, in order, in ``config_keys``; each is an attribute of
    the same name (or a ``_config_<key>`` method giving its saved form)."""

    config_keys: tuple[str, ...] = ()

    def _reads_rigid(self, schema: SceneSchema) -> bool:
        """Whether the model reads ``data['rigid']`` for this schema (when it has rigids)."""
        return True

    def _set_schema(self, schema, in_channels: Mapping[str, int]) -> SceneSchema:
        if isinstance(schema, Mapping):
            schema = SceneSchema.from_dict(schema)
        self.schema = schema
        needed = needed_node_types(schema, in_channels, type(self).__name__, rigid_needed=self._reads_rigid(schema))
        self.in_channels = {key: int(in_channels[key]) for key in needed}
        return schema

    def _config_value(self, key: str) -> Any:
        getter = getattr(self, f"_config_{key}", None)
        return getter() if getter is not None else getattr(self, key)

    def config(self) -> dict[str, Any]:
        """The constructor arguments, as plain data (saved with checkpoints)."""
        return {"schema": self.schema.to_dict(), "in_channels": dict(self.in_channels),
                **{key: self._config_value(key) for key in self.config_keys}}

    def _repr_objects(self) -> str:
        return (f"deformable={list(self.schema.deformable)}, rigid={list(self.schema.rigid)}, "
                f"loads={self.schema.num_loads}, contacts={self.schema.num_contacts}")

    def __repr__(self) -> str:
        args = ", ".join(f"{key}={self._config_value(key)}" for key in self.config_keys)
        return f"{type(self).__name__}({self._repr_objects()}, in_channels={self.in_channels}, {args})"
