"""Teachers for the ARPS state targets: the field cache, the mini teachers' training, the registry.

The network code (adapters, mini encoders) lives in `models.teachers`; this package reads the
dataset, trains the offline teachers and caches their fields for training and diagnostics.
"""

from bench.core.vocabulary import MINI_TEACHERS, PRETRAINED_TEACHERS, TEACHERS
from bench.teachers.cache import TeacherCache, build_cache, cache_dir
from bench.teachers.registry import load_teacher
from bench.teachers.training import PROFILES, TrainArgs, train_teacher

__all__ = [
    "MINI_TEACHERS",
    "PRETRAINED_TEACHERS",
    "PROFILES",
    "TEACHERS",
    "TeacherCache",
    "TrainArgs",
    "build_cache",
    "cache_dir",
    "load_teacher",
    "train_teacher",
]
