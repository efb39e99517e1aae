"""The classifier steps, one function each (``lmaps classify ...``):

- :func:`train_classifier` (:class:`TrainOptions` -> :class:`TrainResult`):
  ``lmaps classify force|audio train``;
- :func:`apply_classifier` (:class:`ApplyOptions` -> :class:`ApplyResult`): ``... apply``;
- :func:`evaluate_classifier` (:class:`EvalOptions` -> :class:`EvalResult`): ``... eval [--cv]``;
- :func:`fuse_timelines` (:class:`FuseOptions` -> :class:`FuseResult`): ``lmaps classify fuse``;
- :func:`score_timeline` (:class:`ScoreTimelineOptions` -> :class:`ScoreTimelineResult`):
  ``lmaps classify score``;
- :func:`stream_audio` (:class:`StreamOptions` -> :class:`StreamResult`):
  ``lmaps classify audio stream``.
"""

from lmaps.workflow.classify_apply import ApplyOptions, ApplyResult, apply_classifier
from lmaps.workflow.classify_eval import (
    CrossValidation,
    EvalOptions,
    EvalResult,
    FoldAccuracy,
    RecordingAccuracy,
    evaluate_classifier,
)
from lmaps.workflow.classify_fuse import (
    FuseOptions,
    FuseResult,
    MapRule,
    ScoreTimelineOptions,
    ScoreTimelineResult,
    fuse_timelines,
    score_timeline,
)
from lmaps.workflow.classify_inputs import Prior, Rename, Sensor
from lmaps.workflow.classify_stream import StreamOptions, StreamResult, stream_audio
from lmaps.workflow.classify_train import TrainOptions, TrainResult, train_classifier

__all__ = [
    "ApplyOptions",
    "ApplyResult",
    "CrossValidation",
    "EvalOptions",
    "EvalResult",
    "FoldAccuracy",
    "FuseOptions",
    "FuseResult",
    "MapRule",
    "Prior",
    "RecordingAccuracy",
    "Rename",
    "ScoreTimelineOptions",
    "ScoreTimelineResult",
    "Sensor",
    "StreamOptions",
    "StreamResult",
    "TrainOptions",
    "TrainResult",
    "apply_classifier",
    "evaluate_classifier",
    "fuse_timelines",
    "score_timeline",
    "stream_audio",
    "train_classifier",
]
