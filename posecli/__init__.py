"""posecli: pose parametric body meshes (SMPL family, built-in bodies) from YAML pose specs.

>>> import posecli
>>> model = posecli.load_model("tiny")
>>> out = model.forward(pose=np.zeros((24, 3)))
>>> out.vertices.shape  # (V, 3)
"""

from posecli.errors import PosecliError
from posecli.model.body import BodyModel, ModelOutput
from posecli.readers import load_model

__version__ = "0.2.0"

__all__ = ["BodyModel", "ModelOutput", "PosecliError", "__version__", "load_model"]
