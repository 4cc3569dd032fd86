"""Reading user input safely: files, YAML documents, and what error messages echo of them.

Every file a user hands shoal (a scenario, a parameter file, the ``scenario.yaml`` of a run
folder) is read through :func:`read_text_file` and parsed through :func:`load_yaml`:

* the file must be a regular file (not a folder, a device such as ``/dev/zero``, or a pipe)
  of at most :data:`MAX_FILE_BYTES`, and UTF-8 text;
* the YAML document may nest at most :data:`MAX_DEPTH` levels and expand, counting every
  alias as the nodes it stands for, to at most :data:`MAX_NODES` nodes, so that a small
  document of nested aliases (a "billion laughs") is refused instead of expanding to
  gigabytes; an alias inside its own anchor (a recursive document) is refused too;
* a mapping may not give one key twice (plain YAML keeps the last silently); merge keys
  (``<<``) still work;
* values are JSON's kinds only: strings, numbers, booleans, null, lists and mappings (a
  ``!!binary``, ``!!set``, ``!!omap``, ``!!pairs`` or date value is refused; quote a date).

Problems raise :class:`~shoal.config.ParamsError` with one line naming the file, the line
and what is wrong. :func:`short_repr` and :func:`bound_message` keep what a message echoes
of an input short; :func:`folder_name` turns a scenario name into a safe folder name.
"""

from __future__ import annotations

import json
import os
import re
import reprlib
import stat
import unicodedata
from pathlib import Path
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, SequenceNode

from shoal.config import ParamsError

__all__ = [
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_NODES",
    "bound_message",
    "flat",
    "folder_name",
    "load_json_file",
    "load_yaml",
    "load_yaml_file",
    "packaged_files",
    "read_bytes_file",
    "read_text_file",
    "short_repr",
]

#: Largest input file, bytes (16 MiB: a scenario with explicit positions and velocities of
#: 100,000 agents takes about 7 MB).
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of a YAML document (a scenario nests 6 levels).
MAX_DEPTH = 32
#: Most nodes a YAML document may expand to, aliases counted as what they stand for
#: (explicit positions and velocities of 100,000 agents are 800,000 nodes).
MAX_NODES = 2_000_000
#: Most characters of a value echoed in a message.
MAX_ECHO = 200
#: Most characters of a whole message.
MAX_MESSAGE = 2000

_BASE = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_MERGE = "tag:yaml.org,2002:merge"


class _DocumentError(yaml.YAMLError):
    """A document the loader refuses; ``line`` is 1-based, or None."""

    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.line = line


class _Loader(_BASE):  # type: ignore[valid-type,misc]
    """The safe YAML loader with the limits of the module docstring."""

    def get_single_node(self) -> Node | None:
        node = super().get_single_node()
        if node is not None:
            _check_graph(node)
        return node

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == _MERGE or not isinstance(key_node, yaml.ScalarNode):
                continue
            key = self.construct_object(key_node)
            line = key_node.start_mark.line + 1
            try:
                first = seen.get(key)
            except TypeError:  # unhashable: the base class reports it
                continue
            if first is not None:
                raise _DocumentError(
                    f"key {short_repr(key)} appears twice in one mapping (first on line "
                    f"{first}); give each key once",
                    line,
                )
            seen[key] = line
        return super().construct_mapping(node, deep=deep)

    def construct_not_json(self, node: Node) -> Any:
        """Refuse a value that is not a string, number, boolean, null, list or mapping."""
        kind = node.tag.rsplit(":", 1)[-1]
        shown = f" ({short_repr(node.value, 60)})" if isinstance(node, yaml.ScalarNode) else ""
        raise _DocumentError(
            f"a {kind} value{shown}: a scenario holds "
            "only strings, numbers, booleans, null, lists and mappings (quote a date or a "
            "text)",
            node.start_mark.line + 1,
        )


for _tag in ("binary", "timestamp", "set", "omap", "pairs"):
    _Loader.add_constructor(f"tag:yaml.org,2002:{_tag}", _Loader.construct_not_json)


def _check_graph(root: Node) -> None:
    """Refuse a node graph that nests too deeply, expands past :data:`MAX_NODES` or holds a
    recursive alias (iterative: no Python recursion on deep documents)."""
    recursive = "an alias refers to a node that contains it (a recursive document): refused"
    sizes: dict[int, int] = {}  # expanded size of each finished collection node
    open_: set[int] = set()  # collection nodes whose children are being visited
    # (node, depth, its collection children or None before they are visited, its scalars)
    stack: list[tuple[Node, int, list[Node] | None, int]] = [(root, 1, None, 0)]
    while stack:
        node, depth, kids, scalars = stack.pop()
        key = id(node)
        if kids is not None:  # children done
            open_.discard(key)
            size = 1 + scalars + sum(sizes[id(c)] for c in kids)
            if size > MAX_NODES:
                raise _DocumentError(
                    f"the document expands to more than {MAX_NODES:,} nodes (aliases counted "
                    "as what they stand for): refused",
                    node.start_mark.line + 1,
                )
            sizes[key] = size
            continue
        if key in sizes:
            continue
        if key in open_:
            raise _DocumentError(recursive, node.start_mark.line + 1)
        if depth > MAX_DEPTH:
            raise _DocumentError(
                f"the document nests more than {MAX_DEPTH} levels deep: refused",
                node.start_mark.line + 1,
            )
        children = _children(node)
        collections = [c for c in children if type(c) is not yaml.ScalarNode]
        open_.add(key)
        stack.append((node, depth, collections, len(children) - len(collections)))
        for child in collections:
            if id(child) in open_:
                raise _DocumentError(recursive, child.start_mark.line + 1)
            if id(child) not in sizes:
                stack.append((child, depth + 1, None, 0))


def _children(node: Node) -> list[Node]:
    if isinstance(node, SequenceNode):
        return list(node.value)
    if isinstance(node, MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _yaml_error_line(err: yaml.YAMLError) -> str:
    """One line from a PyYAML error: where, what."""
    if isinstance(err, _DocumentError):
        where = f"line {err.line}: " if err.line is not None else ""
        return f"{where}{err.message}"
    mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
    problem = getattr(err, "problem", None)
    context = getattr(err, "context", None)
    text = " ".join(str(p) for p in (context, problem) if p) or str(err).split("\n")[0]
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return f"{where}{' '.join(text.split())}"


def load_yaml(text: str, source: str = "input", failure: str = "cannot parse the YAML") -> Any:
    """Parse one YAML document with the limits of the module docstring.

    Parameters
    ----------
    text : str
        The document.
    source : str
        What it is, for messages (a file name, ``--set key``).
    failure : str
        What a message says went wrong before saying where and why.

    Returns
    -------
    Any
        The document's data (None for an empty document).

    Raises
    ------
    ParamsError
        If it cannot be parsed or breaks a limit; one line naming ``source`` and the line.
    """
    if len(text) > MAX_FILE_BYTES:
        raise ParamsError(
            f"{source}: {len(text):,} characters, more than the limit of {MAX_FILE_BYTES:,}"
        )
    loader = _Loader(text)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as err:
        raise ParamsError(f"{source}: {failure}: {_yaml_error_line(err)}") from None
    except RecursionError:
        raise ParamsError(
            f"{source}: the document nests too deeply (at most {MAX_DEPTH} levels)"
        ) from None
    except (ValueError, TypeError, OverflowError) as err:  # a value no type can hold
        why = flat(str(err))
        if "integer string conversion" in why:
            why = "an integer of more than 4300 digits"
        raise ParamsError(f"{source}: {failure}: {why}") from None
    finally:
        loader.dispose()


def read_bytes_file(
    path: str | Path,
    what: str = "file",
    failure: str | None = None,
    limit: int = MAX_FILE_BYTES,
) -> bytes:
    """The bytes of a file shoal reads (a user's file, a file of a run or sweep folder): a
    regular file (not a folder, a device such as ``/dev/zero``, a pipe; a symbolic link counts
    as what it points to) of at most ``limit`` bytes, read with that bound.

    Raises
    ------
    ParamsError
        If it is missing, not a regular file, too large or unreadable; one line naming it.
    """
    path = Path(path)
    head = f"{flat(str(path), 160)}: {failure or f'cannot read the {what}'}"
    try:
        info = path.stat()
    except (OSError, ValueError) as err:
        raise ParamsError(f"{head}: {getattr(err, 'strerror', None) or err}") from None
    if stat.S_ISDIR(info.st_mode):
        raise ParamsError(f"{head}: it is a folder, not a {what} file")
    if not stat.S_ISREG(info.st_mode):
        raise ParamsError(f"{head}: not a regular file (a device, pipe or socket); give a file")
    if info.st_size > limit:
        raise ParamsError(f"{head}: {info.st_size:,} bytes, more than the limit of {limit:,} bytes")
    try:
        # O_NONBLOCK: a file swapped for a pipe after the check does not block the open
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise ParamsError(f"{head}: not a regular file (a device, pipe or socket)")
            data = f.read(limit + 1)
    except OSError as err:
        raise ParamsError(f"{head}: {err.strerror or err}") from None
    if len(data) > limit:
        raise ParamsError(f"{head}: more than the limit of {limit:,} bytes")
    return data


def read_text_file(path: str | Path, what: str = "file", failure: str | None = None) -> str:
    """The text of a user's file: a regular file of at most :data:`MAX_FILE_BYTES`, UTF-8.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What it should be, for messages (``"scenario"``).
    failure : str, optional
        What a message says went wrong (default ``"cannot read the <what>"``).

    Raises
    ------
    ParamsError
        If it is missing, not a regular file, too large, unreadable or not UTF-8.
    """
    data = read_bytes_file(path, what, failure)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        head = f"{flat(str(path), 160)}: {failure or f'cannot read the {what}'}"
        line = data.count(b"\n", 0, err.start) + 1
        raise ParamsError(
            f"{head}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start}, "
            f"line {line}); save it as UTF-8"
        ) from None


def load_json_file(path: str | Path, what: str = "file", limit: int = MAX_FILE_BYTES) -> Any:
    """The JSON document of a file shoal wrote (``metrics.json``, ``progress.json``, ...),
    read with :func:`read_text_file`'s checks and ``limit``; it must be a mapping.

    Raises
    ------
    ParamsError
        If the file cannot be read, is not JSON or not a mapping; one line naming it.
    """
    data = read_bytes_file(path, what, limit=limit)
    head = f"{flat(str(path), 160)}: cannot read the {what}"
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise ParamsError(f"{head}: not JSON ({flat(str(err), 120)})") from None
    if not isinstance(doc, dict):
        raise ParamsError(f"{head}: a {type(doc).__name__}, not a mapping")
    return doc


def load_yaml_file(path: str | Path, what: str = "file", failure: str | None = None) -> Any:
    """:func:`read_text_file` then :func:`load_yaml` (the data; None for an empty file)."""
    failure = failure or f"cannot read the {what}"
    text = read_text_file(path, what, failure)
    return load_yaml(text, flat(str(path), 160), failure=failure)


_REPR = reprlib.Repr()
_REPR.maxstring = MAX_ECHO
_REPR.maxother = MAX_ECHO
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxlevel = 3
_REPR.maxlong = 60


def short_repr(value: Any, limit: int = MAX_ECHO) -> str:
    """``repr(value)`` of at most ``limit`` characters, computed in bounded time (long
    strings and containers are abbreviated with ``...``)."""
    if isinstance(value, str) and len(value) > limit:
        value = value[:limit]
        text = repr(value)[:-1] + "...'"
    else:
        try:
            text = _REPR.repr(value)
        except Exception:
            text = f"<{type(value).__name__}>"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def flat(text: str, limit: int = MAX_ECHO) -> str:
    """``text`` on one line (runs of whitespace become one space), cut to ``limit``
    characters."""
    text = " ".join(str(text)[: 4 * limit].split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def bound_message(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text`` cut to ``limit`` characters, control characters shown as escapes."""
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return "".join(
        c if c == "\n" or unicodedata.category(c)[0] != "C" else repr(c)[1:-1] for c in text
    )


_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


def folder_name(name: str, limit: int = 80) -> str:
    """A folder name from a scenario name: only letters, digits and ``._+-`` (others become
    ``-``), no leading dot (so never ``.`` or ``..``), at most ``limit`` characters; a name
    with nothing left gives ``scenario``."""
    name = unicodedata.normalize("NFKD", str(name)[: 4 * limit])
    safe = _UNSAFE.sub("-", name.replace(os.sep, "-")).strip("-.")[:limit].strip("-.")
    return safe or "scenario"


def packaged_files(*folder: str) -> dict[str, Path]:
    """The YAML files shipped in the package folder ``shoal/<folder...>``: name (the file's
    stem) -> path, sorted by name."""
    from importlib import resources

    root = resources.files("shoal").joinpath(*folder)
    return {
        Path(str(f)).stem: Path(str(f))
        for f in sorted(root.iterdir(), key=lambda p: p.name)
        if f.name.endswith(".yaml")
    }
