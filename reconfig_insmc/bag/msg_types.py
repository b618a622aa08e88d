"""
The message types of a recording: definitions, type hashes and Python classes.

:func:`message_definition` gives the schema text exactly as rosbag2_storage_mcap's
``MessageDefinitionCache`` (ROS 2 Jazzy) stores it: the ``.msg`` text followed, for each nested
type (once each, depth first, dependencies of a type in sorted order), by a line of 80 ``=``, a
line ``MSG: pkg/Type`` and that type's ``.msg`` text, with the fallback to ``ros2idl`` when a
``.msg`` file is missing. The texts are read from ``<share>/<pkg>/msg/``, found through
``ament_index_python`` (set ``AMENT_PREFIX_PATH``). :func:`type_description_hash` reads the
``RIHS01_...`` hash from the type description ``.json`` installed beside the ``.msg`` file, and
:func:`message_class` imports the generated Python class (rclpy's message packages).
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import re
from pathlib import Path
from typing import Any, Tuple

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError

from reconfig_insmc.bag.mcap_common import McapIOError

__all__ = ["message_class", "message_definition", "normalize_type", "type_description_hash"]

_SEPARATOR = "=" * 80

# "foo_msgs/Bar" or "foo_msgs/msg/Bar"
_PACKAGE_TYPENAME_RE = re.compile(
    r"^([a-zA-Z][a-zA-Z0-9_]*)/((?:msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$"
)
# field types of .msg text ("foo_msgs/Bar" in "foo_msgs/Bar[] bar"); `^` = start of text only
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
# includes of .idl text
_IDL_FIELD_TYPE_RE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVE_TYPES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
    }
)
_MAX_RECURSION_DEPTH = 50


class _DefinitionNotFound(Exception):
    pass


class _TypenameNotUnderstood(Exception):
    pass


def _split_type(name: str) -> Tuple[str, str, str]:
    """``pkg/Type`` or ``pkg/msg/Type`` -> (pkg, namespace, Type) or _TypenameNotUnderstood."""
    match = _PACKAGE_TYPENAME_RE.match(name)
    if not match:
        raise _TypenameNotUnderstood(name)
    return match.group(1), (match.group(2) or "msg/").rstrip("/"), match.group(3)


def _share_directory(package: str) -> str:
    try:
        return get_package_share_directory(package, print_warning=False)
    except (PackageNotFoundError, KeyError, LookupError, OSError, ValueError) as exc:
        raise _DefinitionNotFound(
            f"package {package!r} not found by ament_index (AMENT_PREFIX_PATH="
            f"{os.environ.get('AMENT_PREFIX_PATH', '<unset>')!r}): {exc}"
        ) from None


@functools.lru_cache(maxsize=None)
def _load_spec(fmt: str, name: str) -> Tuple[str, Tuple[str, ...]]:
    """(text, sorted dependencies) of one definition file; fmt is 'msg' or 'idl'."""
    package, namespace, type_name = _split_type(name)
    share = _share_directory(package)
    path = Path(share, namespace, type_name + "." + fmt)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError:
        raise _DefinitionNotFound(f"no definition file {path}") from None
    deps = set()
    if fmt == "msg":
        for match in _MSG_FIELD_TYPE_RE.finditer(text):
            dep = match.group(1)
            if dep in _PRIMITIVE_TYPES:
                continue
            deps.add(dep if "/" in dep else package + "/" + dep)
    else:
        deps.update(m.group(1) for m in _IDL_FIELD_TYPE_RE.finditer(text))
    return text, tuple(sorted(deps))  # std::set<std::string> order


def _delimiter(fmt: str, name: str) -> str:
    return f"{_SEPARATOR}\n{'MSG' if fmt == 'msg' else 'IDL'}: {name}\n"


def _full_text(fmt: str, root: str) -> str:
    seen = set()

    def append_recursive(name: str, depth: int) -> str:
        if depth <= 0:
            raise _DefinitionNotFound(f"reached max recursion depth resolving {root}")
        text, deps = _load_spec(fmt, name)
        result = text
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                result += "\n" + _delimiter(fmt, dep) + append_recursive(dep, depth - 1)
        return result

    text = append_recursive(root, _MAX_RECURSION_DEPTH)
    return text if fmt == "msg" else _delimiter(fmt, root) + text


@functools.lru_cache(maxsize=None)
def _definition_cached(msg_type: str) -> Tuple[str, str]:
    try:
        try:
            return "ros2msg", _full_text("msg", msg_type)
        except _DefinitionNotFound as msg_error:
            try:
                return "ros2idl", _full_text("idl", msg_type)
            except _DefinitionNotFound:
                raise msg_error from None
    except _TypenameNotUnderstood:
        raise McapIOError(f"unknown message type {msg_type!r}: expected 'pkg/msg/Type'") from None
    except _DefinitionNotFound as exc:
        raise McapIOError(f"unknown message type {msg_type!r}: {exc}") from None


def normalize_type(msg_type: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``; McapIOError otherwise."""
    if not isinstance(msg_type, str):
        raise McapIOError(f"unknown message type {msg_type!r}: expected a 'pkg/msg/Type' string")
    try:
        package, namespace, type_name = _split_type(msg_type)
    except _TypenameNotUnderstood:
        raise McapIOError(f"unknown message type {msg_type!r}: expected 'pkg/msg/Type'") from None
    if namespace != "msg":
        raise McapIOError(f"unknown message type {msg_type!r}: only msg types can be recorded")
    return f"{package}/msg/{type_name}"


def message_definition(msg_type: str) -> Tuple[str, str]:
    """
    Return ``(schema_encoding, text)`` of ``msg_type`` exactly as rosbag2 stores it.

    ``schema_encoding`` is ``"ros2msg"`` (``"ros2idl"`` if a ``.msg`` file is missing). Raises
    :class:`McapIOError` naming the type if the package or a definition cannot be found.
    """
    return _definition_cached(normalize_type(msg_type))


@functools.lru_cache(maxsize=None)
def type_description_hash(msg_type: str) -> str:
    """``RIHS01_<sha256>`` hash of ``msg_type`` from its installed ``<Type>.json`` (or ``""``)."""
    msg_type = normalize_type(msg_type)
    package, _, type_name = _split_type(msg_type)
    try:
        share = _share_directory(package)
        with open(Path(share, "msg", type_name + ".json"), "rb") as stream:
            description = json.load(stream)
    except (_DefinitionNotFound, OSError, ValueError):
        return ""
    for entry in description.get("type_hashes", ()):
        if entry.get("type_name") == msg_type:
            return str(entry.get("hash_string", ""))
    return ""


@functools.lru_cache(maxsize=None)
def message_class(msg_type: str) -> Any:
    """Return the generated Python class of ``pkg/msg/Type``; McapIOError if there is none."""
    package, namespace, type_name = _split_type(normalize_type(msg_type))
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), type_name)
    except (ImportError, AttributeError) as exc:
        raise McapIOError(
            f"unknown message type {msg_type!r}: no Python message class ({exc})"
        ) from None
