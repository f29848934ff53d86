"""Simulated two-coloured handkerchief: batched PBD cloth (``pbd``), SAPIEN drawing
(``render``) and the shared colour / red-pixel definitions (``colors``)."""

from .colors import GREEN_RGBA, RED_RGBA, is_red, red_fraction
from .pbd import Cloth, ClothConfig, PickPlaceResult

__all__ = ["Cloth", "ClothConfig", "PickPlaceResult", "is_red", "red_fraction",
           "GREEN_RGBA", "RED_RGBA"]
