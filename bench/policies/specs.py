"""Policies the rollout engine serves, resolved from a spec: `expert`, `random`, a checkpoint
directory, `module.path:factory[?key=value&...]` or `path/to/file.py:factory[?key=value&...]`,
any importable object implementing the Policy protocol, or `ws://HOST:PORT`, a policy server
(bench/policies/remote.py; docs/policies.md).

The code of an imported policy is part of its identity: the source of its module and of the
modules it imports from the same directory are hashed into it (`source_hash`), so an edited
policy is evaluated as a new run instead of resuming the old one's stored episodes.

Evaluation workers are separate processes, so a policy travels as its spec string and every
process builds its own from it; nothing here needs the policy object to be picklable.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import json
import os
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qsl, urlencode

import numpy as np

from bench.core.errors import UserError
from bench.core.files import canonical_json
from bench.policies.protocol import Observation, Policy, factory_arguments
from bench.policies.remote import connected, open_remote, parse_remote_spec

if TYPE_CHECKING:
    from bench.suite import Suite

BUILTIN_SPECS = ("expert", "random", "random:images")
SPEC_FORMS = (
    "'expert', 'random', a checkpoint directory with config.json and model.safetensors, "
    "module.path:factory[?key=value&...] (a module on PYTHONPATH or in the current directory), "
    "path/to/file.py:factory[?key=value&...] or ws://HOST:PORT (a policy server)"
)
# What an imported policy must have (bench/policies/protocol.py); `needs_privileged` may be absent.
REQUIRED_ATTRIBUTES = ("name", "needs_images")
REQUIRED_METHODS = ("reset", "act")
# Keyword arguments the harness passes to every factory; a query may not set them.
HARNESS_ARGUMENTS = ("image_sizes", "control_mode")
_DOTTED = r"[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*"
_IMPORT_SPEC = re.compile(rf"(?P<module>{_DOTTED}):(?P<attr>{_DOTTED})(?:\?(?P<query>.*))?", re.S)
# source_hash of each imported policy module's file, taken when it was imported (see
# ImportSpec.source_hash).
_SOURCE_HASHES: dict[str, str] = {}
# A policy by file path: anything up to `.py`, then `:factory` and the same options.
_FILE_SPEC = re.compile(rf"(?P<path>[^?]+\.py):(?P<attr>{_DOTTED})(?:\?(?P<query>.*))?", re.S)


class RandomPolicy:
    """Uniform random actions in [-1, 1], seeded by the episode seed (a floor for tables).

    With `needs_images=True` (spec `random:images`) it is handed rendered cameras at every query
    like a pixel policy, which makes it the null policy of harness benchmarks.
    """

    name = "random"
    needs_privileged = False

    def __init__(self, chunk: int = 8, action_dim: int = 4, needs_images: bool = False) -> None:
        self.chunk, self.action_dim, self.needs_images = chunk, action_dim, needs_images
        self._rng = np.random.default_rng(0)

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: Observation) -> np.ndarray:
        if self.needs_images and not obs.images:
            raise ValueError("random:images expects rendered cameras")
        return self._rng.uniform(-1, 1, size=(self.chunk, self.action_dim)).astype(np.float32)


def load_policy(spec: str, suite: Suite | None = None, device: str = "cpu") -> Policy:
    """Builds the policy of `spec` (see the module docstring).

    `suite` is needed by import specs only: their factory is handed the suite's camera sizes and
    control mode. `device` is where a checkpoint runs (cpu, cuda or auto); the other forms
    ignore it. Raises UserError naming the spec when it cannot be resolved.
    """
    if spec == "expert":
        from bench.policies.expert import ExpertPolicy

        return ExpertPolicy()
    if spec == "random":
        return RandomPolicy()
    if spec == "random:images":
        return RandomPolicy(needs_images=True)
    remote = parse_remote_spec(spec)
    if remote is not None:  # connects; a failure is reported by prepare_policy or act
        return open_remote(remote, suite)
    imported = parse_import_spec(spec)
    if imported is not None:
        if suite is None:
            raise ValueError(f"policy {spec!r}: an import spec needs the suite it is built for")
        return imported.build(suite)
    _check_checkpoint(spec)
    from bench.policies.checkpoint import CheckpointPolicy

    return CheckpointPolicy(Path(spec), device=device)


def prepare_policy(spec: str, suite: Suite, connect_timeout: float | None = None) -> Policy | None:
    """Checks `spec` before an evaluation does any work (no run in the store, no progress bar,
    no scene), so that a typo fails at once with the spec named.

    Returns the built policy where checking meant building it (an import spec: its factory may
    refuse its arguments, and its `weights_hash` enters the run's identity), else None: a
    checkpoint is only checked for its files here, since loading it in the parent process would
    be wasted when workers load their own. A policy server is waited for up to
    `connect_timeout` seconds (None: the client's default) if it refuses the connection: it
    may still be loading its weights.
    """
    if spec in BUILTIN_SPECS:
        return None
    remote = parse_remote_spec(spec)
    if remote is not None:  # the server's metadata enters the run's identity
        return connected(open_remote(remote, suite, connect_timeout))
    if parse_import_spec(spec) is not None:
        return load_policy(spec, suite)
    _check_checkpoint(spec)
    return None


def identity_needs_policy(spec: str) -> bool:
    """Whether `policy_identity` needs the built policy: an import spec (its `weights_hash`) or a
    policy server (its metadata)."""
    return parse_remote_spec(spec) is not None or parse_import_spec(spec) is not None


def _check_checkpoint(spec: str) -> None:
    path = Path(spec)
    if not (path / "config.json").is_file():
        why = "no such directory" if not path.exists() else "no config.json in it"
        raise UserError(f"policy {spec!r}: expected {SPEC_FORMS} ({why})")


def policy_identity(spec: str, policy: object | None = None) -> str:
    """What makes two policies the same, stored in the run config (so it enters the run id).

    The name for built-in policies, for a checkpoint a hash of its weights and model config
    (`checkpoint_identity`: never its path), and for an import spec
    `import:` + the module and factory with the query sorted, `@` + the hash of the policy's
    source (`source_hash`), then `#` + the object's `weights_hash` where it has one; for a
    policy server its address without options, followed by `#` + what its metadata says it
    serves (bench/policies/remote.py). An import spec and a policy server therefore need the
    `policy` built from them.
    """
    if spec in BUILTIN_SPECS:
        return spec
    if parse_remote_spec(spec) is not None:
        if policy is None:
            raise ValueError(f"policy {spec!r}: the identity of a policy server needs its client")
        return str(connected(policy).identity)
    imported = parse_import_spec(spec)
    if imported is not None:
        if policy is None:
            raise ValueError(f"policy {spec!r}: the identity of an import spec needs its policy")
        digest = weights_hash(spec, policy)
        source = imported.source_hash()
        return (
            f"import:{imported.canonical}"
            + (f"@{source}" if source else "")
            + (f"#{digest}" if digest else "")
        )
    return checkpoint_identity(Path(spec))


# What of a checkpoint's config.json decides what its policy does; the rest (the training
# config, the data folder's path, the device, timings) says how it was made.
IDENTITY_FIELDS = ("format", "model", "normalization", "image_size")


def checkpoint_identity(path: Path) -> str:
    """`checkpoint:` + a hash of the model config and normalisation that config.json gives and
    of the weights' tensors (bench.core.digests): the same weights in another folder, or moved,
    are the same policy; nothing in it is a path. (Runs stored before this rule hashed
    config.json's bytes, which held the data folder's path; their stored identities stay as
    they are.)"""
    from bench.core.digests import checkpoint_digest, combined

    try:
        config = json.loads((path / "config.json").read_text())
    except (OSError, ValueError) as err:
        raise UserError(f"{path / 'config.json'}: not a readable checkpoint ({err})") from None
    described = canonical_json({k: config.get(k) for k in IDENTITY_FIELDS})
    parts = {"config": hashlib.sha256(described.encode()).hexdigest(),
             "weights": checkpoint_digest(path) or "no weights"}  # fmt: skip
    return f"checkpoint:{combined(parts)}"


def legacy_checkpoint_identity(path: Path) -> str:
    """The identity runs stored before `checkpoint_identity`: a hash of config.json's and
    model.safetensors' bytes (config.json names the data folder's absolute path, so it changes
    when a checkpoint is trained in or copied to another folder)."""
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        f = path / name
        if f.is_file():
            h.update(f.read_bytes())
    return f"checkpoint:{h.hexdigest()[:16]}"


def is_identity_of(stored: str | None, spec: str, policy: object | None = None) -> bool:
    """Whether a run's stored policy identity is the policy of `spec` now: its identity, or for
    a checkpoint also the identity runs stored before identities named no path."""
    if stored is None or stored == policy_identity(spec, policy):
        return True
    if spec in BUILTIN_SPECS or identity_needs_policy(spec):
        return False
    return stored == legacy_checkpoint_identity(Path(spec))


def training_hosts(spec: str) -> list[Any]:
    """The host classes that trained the policy of `spec` (bench/training/hosts.py): those a
    checkpoint records, `[untrained]` for the scripted expert and the random policy, `[unknown]`
    for anything else (an import spec, a policy server, a checkpoint that records none)."""
    from bench.core.host import UNKNOWN, UNTRAINED

    if spec in BUILTIN_SPECS:
        return [UNTRAINED]
    path = Path(spec)
    if parse_remote_spec(spec) is None and (path / "config.json").is_file():
        from bench.training.hosts import training_hosts as recorded

        return list(recorded(path))
    return [UNKNOWN]


def checkpoint_training_seed(spec: str) -> int | None:
    """The training seed recorded in a checkpoint directory's config.json (`config.seed`), or
    None for anything else (a built-in policy, an import spec, a server, a file without it)."""
    path = Path(spec) / "config.json"
    if spec in BUILTIN_SPECS or not path.is_file():
        return None
    try:
        seed = json.loads(path.read_text()).get("config", {}).get("seed")
    except (OSError, ValueError, AttributeError):
        return None
    return seed if isinstance(seed, int) and not isinstance(seed, bool) else None


def default_run_name(spec: str) -> str:
    """A run name for `eval` without `--name`: a checkpoint's directory name, for an import
    spec `module.factory` with its options (`example_policy.make_policy-speed=0.5`; a file's
    module is its name without `.py`), for a policy server its address (`ws-127.0.0.1_8000`);
    the name becomes part of an output directory, so characters outside [\\w.=-] are replaced."""
    remote = parse_remote_spec(spec)
    if remote is not None:  # ws://127.0.0.1:8000 -> ws-127.0.0.1_8000
        return re.sub(r"[^\w.=-]+", "_", remote.url.replace("://", "-", 1)).strip("_")
    imported = parse_import_spec(spec)
    if imported is None:
        return Path(spec).name
    options = "".join(f"-{k}={v}" for k, v in sorted(imported.options.items()))
    return re.sub(r"[^\w.=-]+", "_", f"{imported.module}.{imported.attr}{options}")


# -- policies by import path ---------------------------------------------------------------------


@dataclass(frozen=True)
class ImportSpec:
    """A parsed `module.path:factory[?key=value&...]` or `path/to/file.py:factory[?...]`.

    Attributes:
        text: the spec as written, for messages.
        module: the dotted module path, imported with importlib; for a file, its name without
            `.py` (the module it is loaded as).
        attr: the factory's (dotted) name in the module.
        options: the query's key=value pairs, passed to the factory as string keyword arguments.
        path: the file of the file form (relative to the current directory as written), else None.
    """

    text: str
    module: str
    attr: str
    options: dict[str, str]
    path: Path | None = None

    @property
    def canonical(self) -> str:
        """The spec with its options sorted: `?a=1&b=2` and `?b=2&a=1` are the same policy. A
        file is named by its module name, not its directory: where the file lies (and the
        directory a command runs from) does not change what it is; its source hash does."""
        query = urlencode(sorted(self.options.items()), safe="/:,")
        return f"{self.module}:{self.attr}" + (f"?{query}" if query else "")

    def fail(self, problem: str) -> UserError:
        return UserError(f"policy {self.text!r}: {problem}")

    def build(self, suite: Suite) -> Policy:
        """Imports the factory, calls it with the harness's keyword arguments and the options,
        and checks that the result implements the Policy protocol."""
        factory = self.factory()
        kwargs: dict[str, Any] = {**factory_arguments(suite), **self.options}
        try:
            policy = factory(**kwargs)
        except UserError as err:
            raise self.fail(str(err)) from None
        except Exception as err:
            names = ", ".join(kwargs)
            raise self.fail(
                f"{self.module}:{self.attr}({names}) raised {type(err).__name__}: {err}"
            ) from err
        self.check(policy)
        return policy

    def factory(self) -> Callable[..., Any]:
        """The imported factory. The current directory is appended to sys.path first, so that a
        module in the directory `perturbation-suite` runs from needs no PYTHONPATH (a console
        script, unlike `python -m`, does not search it); appended, it never shadows a package."""
        if os.getcwd() not in sys.path:
            sys.path.append(os.getcwd())
        target: Any = self._load_file() if self.path is not None else self._import_module()
        self.source_hash()  # taken now: the code that runs is the code that was imported
        for part in self.attr.split("."):
            if not hasattr(target, part):
                owner = getattr(target, "__name__", type(target).__name__)
                raise self.fail(f"{owner} has no attribute {part!r}")
            target = getattr(target, part)
        if not callable(target):
            kind = type(target).__name__
            raise self.fail(
                f"{self.module}:{self.attr} is not callable (type {kind}); expected a factory "
                "function or class"
            )
        return target

    def _import_module(self) -> Any:
        """The module of the dotted form, or a UserError naming both ways to give a policy."""
        try:
            return importlib.import_module(self.module)
        except ModuleNotFoundError as err:
            if err.name and (self.module + ".").startswith(err.name + "."):
                raise self.fail(
                    f"no module named {err.name!r} (searched sys.path and the current "
                    f"directory); give the file's path instead (path/to/{err.name}.py:"
                    f"{self.attr}) or put its directory on PYTHONPATH"
                ) from None
            raise self.fail(f"importing {self.module} failed: {err}") from err
        except Exception as err:
            raise self.fail(f"importing {self.module} raised {type(err).__name__}: {err}") from err

    def _load_file(self) -> Any:
        """The module of the file form, loaded under its name. Its directory is appended to
        sys.path, so that the modules it imports from beside it are found as they would be by
        `python file.py`; a module of that name already loaded from another file is refused
        rather than silently reused."""
        assert self.path is not None
        path = self.path.resolve()
        if not path.is_file():
            why = "it is a directory" if path.is_dir() else "no such file"
            raise self.fail(f"{self.path}: expected a Python file ({why}; a relative path is "
                            f"relative to the current directory, {Path.cwd()})")  # fmt: skip
        if str(path.parent) not in sys.path:
            sys.path.append(str(path.parent))
        loaded = sys.modules.get(self.module)
        if loaded is not None:
            if Path(getattr(loaded, "__file__", "") or "").resolve() == path:
                return loaded
            raise self.fail(
                f"a module named {self.module!r} is already imported from "
                f"{getattr(loaded, '__file__', 'elsewhere')}; rename {self.path.name}"
            )
        spec = importlib.util.spec_from_file_location(self.module, path)
        if spec is None or spec.loader is None:
            raise self.fail(f"{self.path}: cannot be loaded as a Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[self.module] = module  # as an import does: dataclasses and pickle look here
        try:
            spec.loader.exec_module(module)
        except Exception as err:
            del sys.modules[self.module]
            raise self.fail(f"loading {self.path} raised {type(err).__name__}: {err}") from err
        return module

    def source_hash(self) -> str | None:
        """The hash of the policy's code (`source_hash` of its module's file), or None where the
        module has no source file (a compiled or built-in one). Call after `factory()`. It is
        the hash of the files as they were when the module was first imported in this process,
        since a module is imported once: an edit made later runs in the next process only."""
        module = sys.modules.get(self.module)
        file = getattr(module, "__file__", None)
        if not file or not file.endswith(".py") or not Path(file).is_file():
            return None
        key = str(Path(file).resolve())
        if key not in _SOURCE_HASHES:
            _SOURCE_HASHES[key] = source_hash(Path(file))
        return _SOURCE_HASHES[key]

    def check(self, policy: object) -> None:
        """Refuses a result that lacks part of the Policy protocol, naming every missing part."""
        missing = [a for a in REQUIRED_ATTRIBUTES if not hasattr(policy, a)]
        missing += [m for m in REQUIRED_METHODS if not callable(getattr(policy, m, None))]
        if missing:
            raise self.fail(
                f"{self.module}:{self.attr} returned a {type(policy).__name__} without "
                f"{', '.join(missing)}; expected an object with name, needs_images, reset(task, "
                "instruction, seed) and act(obs) (the Policy protocol, bench/policies/protocol.py)"
            )


def parse_import_spec(spec: str) -> ImportSpec | None:
    """The import form of `spec`, or None when it is another form (a built-in name, an existing
    directory, a path). Raises UserError for an import spec with a malformed query."""
    if spec in BUILTIN_SPECS or Path(spec).is_dir():
        return None
    by_file = _FILE_SPEC.fullmatch(spec)
    if by_file is not None:
        path = Path(by_file["path"])
        options = _parse_query(spec, by_file["query"])
        if not path.stem.isidentifier():
            raise UserError(f"policy {spec!r}: {path.name} is not a Python module name (expected "
                            "letters, digits and _ before .py)")  # fmt: skip
        return ImportSpec(spec, path.stem, by_file["attr"], options, path)
    match = _IMPORT_SPEC.fullmatch(spec)
    if match is None:
        return None
    options = _parse_query(spec, match["query"])
    return ImportSpec(spec, match["module"], match["attr"], options)


def _parse_query(spec: str, query: str | None) -> dict[str, str]:
    """`key=value&key2=value2` (URL query syntax, %-escapes decoded) -> {key: value}."""
    if query is None:
        return {}
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=True)
    except ValueError:
        raise UserError(
            f"policy {spec!r}: expected key=value pairs joined by & after '?' (got {query!r})"
        ) from None
    options: dict[str, str] = {}
    for key, value in pairs:
        if not key.isidentifier():
            raise UserError(f"policy {spec!r}: option {key!r} is not a Python identifier")
        if key in HARNESS_ARGUMENTS:
            raise UserError(f"policy {spec!r}: option {key!r} is set by the harness from the suite")
        if key in options:
            raise UserError(f"policy {spec!r}: option {key!r} given twice")
        options[key] = value
    return options


def weights_hash(spec: str, policy: object) -> str | None:
    """The policy's `weights_hash` (an attribute, or a method called without arguments) as a
    string, or None where it has none: it tells apart two runs of one spec whose weights differ."""
    value = getattr(policy, "weights_hash", None)
    if callable(value):
        try:
            value = value()
        except Exception as err:
            raise UserError(
                f"policy {spec!r}: weights_hash() raised {type(err).__name__}: {err}"
            ) from err
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise UserError(f"policy {spec!r}: weights_hash must be a non-empty string (got {value!r})")
    return value


# -- the identity of a policy's code -------------------------------------------------------------


def source_hash(file: Path) -> str:
    """A hash (16 hex digits) of `file` and of the modules it imports, directly or through one
    another, from its own directory: what an edit of the policy's code changes. Modules found
    elsewhere (installed packages, the standard library) are not part of it."""
    h = hashlib.sha256()
    for local in sorted(local_sources(file), key=lambda p: p.as_posix()):
        h.update(local.relative_to(file.parent).as_posix().encode() + b"\0")
        h.update(local.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def local_sources(file: Path) -> set[Path]:
    """`file` and every module of its directory (`name.py`, or a package `name/__init__.py` and
    its modules) that it imports, followed transitively. A file that does not parse is kept
    with its bytes, its imports unknown (importing it fails anyway)."""
    root = file.parent.resolve()
    seen: set[Path] = set()
    todo = [file.resolve()]
    while todo:
        current = todo.pop()
        if current in seen:
            continue
        seen.add(current)
        try:
            tree = ast.parse(current.read_bytes(), filename=str(current))
        except (SyntaxError, ValueError):
            continue
        for dotted in _imported_names(tree, current, root):
            todo += [f for f in _module_files(root, dotted) if f not in seen]
    return seen


def _imported_names(tree: ast.AST, current: Path, root: Path) -> list[str]:
    """The dotted module names an AST imports, relative ones (`from . import x`, `from .x
    import y`) resolved against the directory of `current` below `root`."""
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative to the current file's package, inside the directory
                package = current.parent.relative_to(root).parts
                up = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                base = ".".join([*up, *([base] if base else [])])
            # `from pkg import mod` may import a module: try each name below the base too.
            names += [base] if base else []
            names += [f"{base}.{a.name}" if base else a.name for a in node.names if a.name != "*"]
    return names


def _module_files(root: Path, dotted: str) -> list[Path]:
    """The files under `root` that importing `dotted` executes: each package's `__init__.py` on
    the way and the module itself (`a/b.py` or `a/b/__init__.py`); none for a name not there."""
    found: list[Path] = []
    here = root
    for part in dotted.split("."):
        if not part.isidentifier():
            break
        if (here / f"{part}.py").is_file():
            found.append(here / f"{part}.py")
            break
        if not (here / part / "__init__.py").is_file():
            break
        here = here / part
        found.append(here / "__init__.py")
    return found
