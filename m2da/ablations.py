"""The paper's ablations as named model variants: which inputs, and which of DA and LVAFusion.

    cfg = variant(preset("lite"), "three_cameras_da")
    m2da-train drive ... --variant lvafusion_only

Inputs study (Table III of the paper): front camera; three cameras; three cameras + DA;
+ LiDAR, which is M2DA. Modules study: neither DA nor LVAFusion; DA only; LVAFusion only;
both (= M2DA). Without LVAFusion the view tokens are concatenated straight into the encoder,
as InterFuser does; LVAFusion needs LiDAR, so the variants without LiDAR concatenate too.
"""

from __future__ import annotations

from .config import ConfigError, M2DAConfig

CAMERAS = ("left", "front", "right")
VARIANTS: dict[str, tuple[tuple[str, ...], bool]] = {  # name -> (views, lvafusion)
    "front": (("front",), False),
    "three_cameras": (CAMERAS, False),
    "three_cameras_da": ((*CAMERAS, "front_da"), False),
    "m2da": ((*CAMERAS, "front_da", "lidar"), True),
    "neither": ((*CAMERAS, "lidar"), False),
    "da_only": ((*CAMERAS, "front_da", "lidar"), False),
    "lvafusion_only": ((*CAMERAS, "lidar"), True),
}
INPUT_STUDY = ("front", "three_cameras", "three_cameras_da", "m2da")
MODULE_STUDY = ("neither", "da_only", "lvafusion_only", "m2da")


def variant(cfg: M2DAConfig, name: str) -> M2DAConfig:
    """`cfg` with the views and fusion of variant `name`."""
    if name not in VARIANTS:
        raise ConfigError(f"variant={name!r}: expected one of {sorted(VARIANTS)}")
    views, lvafusion = VARIANTS[name]
    return cfg.replace(fusion={"views": views, "lvafusion": lvafusion})
