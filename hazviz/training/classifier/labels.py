"""What the crop classifier tells apart and how it crops: its outputs (background and the 13
placards), its crop size and margin, and the skull pair it is trained hardest on."""

from __future__ import annotations

from hazviz.data.frame import CLASS_NAMES
from hazviz.detect.classify import BACKGROUND

SIZE = 96
MARGIN = 0.10
NAMES = (BACKGROUND,) + tuple(CLASS_NAMES[c] for c in sorted(CLASS_NAMES))  # output k is category k; 0 background
SKULLS = (4, 10)  # inhalation-hazard 2.3, poison 6.1
SKULL_WEIGHT = 3.0  # the skull pair is drawn this many times as often as another placard
TWIN = {4: 10, 10: 4}  # the skull placards differ only in the class digit (and a hair of the inner border)
