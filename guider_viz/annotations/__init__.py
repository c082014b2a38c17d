"""Ground-truth labels of recordings: the SQLite label store, its JSON format and ground-truth import."""

from guider_viz.annotations.io import (
    FORMAT,
    export_data,
    export_json,
    ground_truth_labels,
    import_ground_truth,
    import_json,
    parse_labels,
)
from guider_viz.annotations.store import (
    FIELDS,
    SCHEMA_VERSION,
    AuditEntry,
    ChangeSet,
    LabelStore,
    RecordingLabels,
    StepLabels,
    Target,
)

__all__ = [
    "FIELDS",
    "FORMAT",
    "SCHEMA_VERSION",
    "AuditEntry",
    "ChangeSet",
    "LabelStore",
    "RecordingLabels",
    "StepLabels",
    "Target",
    "export_data",
    "export_json",
    "ground_truth_labels",
    "import_ground_truth",
    "import_json",
    "parse_labels",
]
