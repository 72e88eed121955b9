"""Task adapters: one small object per ManiSkill task, and the registry the suites read.

`bench.tasks.maniskill` registers the built-in tasks on import; a suite may name any other
adapter by import path (`adapter: mypkg.tasks:MY_ADAPTER`). See docs/tasks.md.
"""

from bench.tasks import maniskill as _builtin  # noqa: F401 - registers the built-ins
from bench.tasks.adapter import (
    DEFAULT_WORKSPACE,
    TaskAdapter,
    get_adapter,
    import_adapter,
    make_expert,
    register,
    registered_tasks,
)

__all__ = [
    "DEFAULT_WORKSPACE",
    "TaskAdapter",
    "get_adapter",
    "import_adapter",
    "make_expert",
    "register",
    "registered_tasks",
]
