"""M2DA: multi-modal fusion transformer with driver attention (Xu et al.).

Importing the package imports neither torch nor any model code; numpy-only parts
(`config`, `preprocess`, `objects`, `tracking`, `controller`, `saliency`) stay light.
The model is built with `m2da.model.build(config)`.
"""

__version__ = "0.1.0"
