"""Dataset exporters: ``opacify export DIR --format NAME OUT``.

``EXPORTERS`` maps a format name to ``export(root, out, **options) -> dict`` (a summary). Each
format lives in its own module here and is registered by an explicit import below; importing this
package has no other side effects.

Every file an exporter writes whose name comes from the data (sample keys, object ids) goes through
``generator.dataset.integrity.inside(OUT, ...)``: a downloaded dataset must not be able to write outside OUT.
"""

from __future__ import annotations

from generator.export.bop import export_bop
from generator.export.cleargrasp import export_cleargrasp
from generator.export.coco import export_coco
from generator.export.controlnet import export_controlnet
from generator.export.nerf import export_nerf
from generator.export.transcg import export_transcg
from generator.export.yolo import export_yolo

EXPORTERS = {}
EXPORTERS["controlnet"] = export_controlnet
EXPORTERS["transcg"] = export_transcg
EXPORTERS["cleargrasp"] = export_cleargrasp
EXPORTERS["bop"] = export_bop
EXPORTERS["nerf"] = export_nerf
EXPORTERS["coco"] = export_coco
EXPORTERS["yolo"] = export_yolo
