"""The body model: :class:`BodyModel` (validated arrays and the forward pass), the SMPL family
(tables, layouts, family inputs) and the bodies generated in code."""

from posecli.model.body import BodyModel, ModelOutput

__all__ = ["BodyModel", "ModelOutput"]
