"""An object's state as a plain tree, and back, without pickle.

A training checkpoint must hold the environment (simulator state, per-vehicle generators, task
progress, the cascade's PID memory) yet run no code when it is read. :func:`capture` walks an
object's attributes (``__dict__`` and ``__slots__``) and turns them into dicts, lists, strings,
numbers and tensors, which ``torch.load(weights_only=True)`` reads without unpickling anything.
:func:`restore` writes such a tree back into a *template*: a fresh object built the normal way
(``make_env`` with the run's configuration). The file supplies values only; every class, every
function and every object's structure comes from the template, never from the file.

Arrays are restored in place where shape and dtype match, so arrays two objects share (a
``Vehicles`` batch held by the core and by its simulator) stay shared; objects reached twice are
stored once and checked to be the same object in the template.
"""

from __future__ import annotations

import enum
import types
from typing import Any

import numpy as np
import torch

_SKIP = (types.FunctionType, types.BuiltinFunctionType, types.MethodType, types.ModuleType, type, np.dtype,
         property, staticmethod, classmethod)
"""Attribute values that are code or types, not state: kept from the template."""

_BIT_GENERATORS = {"PCG64": np.random.PCG64, "PCG64DXSM": np.random.PCG64DXSM, "Philox": np.random.Philox,
                   "SFC64": np.random.SFC64, "MT19937": np.random.MT19937}
"""The only classes a tree may name: NumPy's bit generators, to rebuild a generator the
template does not have yet (a vehicle seeded after the template was built)."""

_OBJ, _REF, _ID, _ARRAY, _GEN, _ENUM = "__obj__", "__ref__", "__id__", "__ndarray__", "__generator__", "__enum__"
_LIST, _TUPLE, _DICT, _ITEMS = "__list__", "__tuple__", "__dict__", "__items__"


class StateMismatch(ValueError):
    """The tree does not fit the template (another quadrl version or another configuration)."""


def _is_walked(value: Any) -> bool:
    """Objects whose attributes are captured: quadrl's own and Gymnasium's (environments,
    wrappers, spaces), and any plain object of those packages' subclasses."""
    module = type(value).__module__ or ""
    return module.split(".")[0] in ("quadrl", "gymnasium") and not isinstance(value, (enum.Enum, type))


def _slots(cls: type) -> list[str]:
    names = []
    for klass in cls.__mro__:
        slots = klass.__dict__.get("__slots__", ())
        names += [slots] if isinstance(slots, str) else [s for s in slots if s not in ("__dict__", "__weakref__")]
    return names


def _attributes(obj: Any) -> dict[str, Any]:
    attrs = {name: getattr(obj, name) for name in _slots(type(obj)) if hasattr(obj, name)}
    attrs.update(getattr(obj, "__dict__", {}))
    return attrs


def capture(obj: Any) -> Any:
    """The state of ``obj`` as a tree of dicts, lists, str, int, float, bool, None and tensors."""
    seen: dict[int, int] = {}
    keep_alive: list[Any] = []  # ids stay unique only while the objects live

    def walk(value: Any, where: str) -> Any:
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        if isinstance(value, enum.Enum):
            return {_ENUM: walk(value.value, where)}
        if isinstance(value, np.generic):
            return value.item()
        if isinstance(value, np.ndarray):
            if value.dtype == object:
                raise TypeError(f"cannot checkpoint {where}: an object array")
            return {_ARRAY: torch.from_numpy(np.ascontiguousarray(value).copy())}
        if isinstance(value, torch.Tensor):
            return value.detach().clone()
        if isinstance(value, np.random.Generator):
            return {_GEN: value.bit_generator.state}
        if isinstance(value, _SKIP) or callable(value) and not _is_walked(value):
            return None
        if id(value) in seen:
            return {_REF: seen[id(value)]}
        if not isinstance(value, (list, tuple, dict)) and not _is_walked(value):
            raise TypeError(f"cannot checkpoint {where}: {type(value).__module__}.{type(value).__qualname__} is not plain data")
        key = seen[id(value)] = len(seen)
        keep_alive.append(value)
        if isinstance(value, list):
            return {_LIST: [walk(v, f"{where}[{k}]") for k, v in enumerate(value)], _ID: key}
        if isinstance(value, tuple):
            return {_TUPLE: [walk(v, f"{where}[{k}]") for k, v in enumerate(value)], _ID: key}
        if isinstance(value, dict):
            if all(isinstance(k, str) for k in value):
                return {_DICT: {k: walk(v, f"{where}.{k}") for k, v in value.items()}, _ID: key}
            return {_ITEMS: [[walk(k, where), walk(v, f"{where}[{k!r}]")] for k, v in value.items()], _ID: key}
        return {_OBJ: {k: walk(v, f"{where}.{k}") for k, v in _attributes(value).items()}, _ID: key}

    return walk(obj, type(obj).__name__)


def restore(template: Any, tree: Any) -> Any:
    """``template`` with the state of ``tree`` written into it (in place where it is mutable);
    returns the restored value. Raises :class:`StateMismatch` where the two do not fit."""
    objects: dict[int, Any] = {}

    def fail(where: str, why: str):
        raise StateMismatch(f"{where}: {why}")

    def node(value: Any, kind: str) -> bool:
        return isinstance(value, dict) and kind in value

    def register(value: Any, built: Any) -> Any:
        objects[value[_ID]] = built
        return built

    def plain(value: Any, where: str) -> Any:
        """A tree value with no template to follow (the template's attribute was None)."""
        if isinstance(value, dict):
            if _REF in value:
                if value[_REF] not in objects:
                    fail(where, "refers to an object not restored yet")
                return objects[value[_REF]]
            if _ARRAY in value:
                return value[_ARRAY].numpy().copy()
            if _GEN in value:
                return generator(None, value[_GEN], where)
            if _LIST in value:
                built = register(value, [])
                built += [plain(v, f"{where}[{k}]") for k, v in enumerate(value[_LIST])]
                return built
            if _TUPLE in value:
                return register(value, tuple(plain(v, f"{where}[{k}]") for k, v in enumerate(value[_TUPLE])))
            if _DICT in value:
                built = register(value, {})
                built.update({k: plain(v, f"{where}.{k}") for k, v in value[_DICT].items()})
                return built
            if _ITEMS in value:
                built = register(value, {})
                built.update({plain(k, where): plain(v, where) for k, v in value[_ITEMS]})
                return built
            fail(where, "holds an object the fresh environment does not have")
        if isinstance(value, torch.Tensor):
            return value.clone()
        if value is not None and not isinstance(value, (bool, int, float, str)):
            fail(where, f"holds a {type(value).__name__}")
        return value

    def generator(current, state: Any, where: str) -> np.random.Generator:
        name = state.get("bit_generator") if isinstance(state, dict) else None
        if name not in _BIT_GENERATORS:
            fail(where, f"bit generator {name!r} is not one of {sorted(_BIT_GENERATORS)}")
        if not isinstance(current, np.random.Generator) or type(current.bit_generator).__name__ != name:
            current = np.random.Generator(_BIT_GENERATORS[name]())
        try:
            current.bit_generator.state = state
        except (TypeError, ValueError, KeyError) as e:
            fail(where, f"generator state not accepted ({e})")
        return current

    def walk(current: Any, value: Any, where: str) -> Any:
        if node(value, _REF):
            if value[_REF] not in objects or objects[value[_REF]] is not current:
                fail(where, "is shared differently in the fresh environment")
            return current
        if isinstance(current, _SKIP):
            return current
        if current is None:
            return plain(value, where)
        if isinstance(current, enum.Enum):
            if not node(value, _ENUM):
                fail(where, f"expected a {type(current).__name__}")
            try:
                return type(current)(value[_ENUM])
            except ValueError as e:
                fail(where, str(e))
        if isinstance(current, np.ndarray):
            if isinstance(value, (bool, int, float)):  # a setting one number holds for all, here as in the run
                return value
            if not node(value, _ARRAY) or not isinstance(value[_ARRAY], torch.Tensor):
                fail(where, "expected an array")
            saved = value[_ARRAY].numpy()
            if saved.shape == current.shape and saved.dtype == current.dtype and current.flags.writeable:
                current[...] = saved
                return current
            return saved.copy()
        if isinstance(current, np.random.Generator):
            if not node(value, _GEN):
                fail(where, "expected a generator")
            return generator(current, value[_GEN], where)
        if isinstance(current, torch.Tensor):
            if not isinstance(value, torch.Tensor) or value.shape != current.shape:
                fail(where, "expected a tensor of the same shape")
            with torch.no_grad():
                current.copy_(value)
            return current
        if isinstance(current, (bool, int, float, np.generic)) and node(value, _ARRAY) and isinstance(value[_ARRAY], torch.Tensor):
            # A number in the fresh object, an array in the run: a per-vehicle setting that was one
            # shared number when the object was built (the motor delay's blend once each vehicle
            # draws its own).
            return value[_ARRAY].numpy().copy()
        if isinstance(current, (bool, int, float, str, np.generic)):
            if value is not None and not isinstance(value, (bool, int, float, str)):
                fail(where, f"expected a {type(current).__name__}")
            return type(current)(value) if isinstance(current, np.generic) and value is not None else value
        if isinstance(current, list):
            if not node(value, _LIST):
                fail(where, "expected a list")
            register(value, current)
            items = value[_LIST]
            if len(items) != len(current) and not all(_plain_like(c) for c in current):
                fail(where, f"has {len(items)} entries, the fresh environment {len(current)}")
            if len(items) != len(current):
                current[:] = [plain(v, f"{where}[{k}]") for k, v in enumerate(items)]
            else:
                for k, v in enumerate(items):
                    current[k] = walk(current[k], v, f"{where}[{k}]")
            return current
        if isinstance(current, tuple):
            if not node(value, _TUPLE) or len(value[_TUPLE]) != len(current):
                fail(where, f"expected a tuple of {len(current)}")
            items = [walk(c, v, f"{where}[{k}]") for k, (c, v) in enumerate(zip(current, value[_TUPLE]))]
            rebuilt = type(current)(*items) if hasattr(current, "_fields") else type(current)(items)
            try:  # an unchanged tuple stays the template's own object, so other references to it still match
                same = bool(rebuilt == current)
            except (ValueError, TypeError):  # arrays inside: no single truth value
                same = False
            return register(value, current if same else rebuilt)
        if isinstance(current, dict):
            if node(value, _DICT):
                register(value, current)
                for k, v in value[_DICT].items():
                    current[k] = walk(current.get(k), v, f"{where}.{k}")
                return current
            if node(value, _ITEMS):
                register(value, current)
                for k, v in value[_ITEMS]:
                    key = plain(k, where)
                    current[key] = walk(current.get(key), v, f"{where}[{key!r}]")
                return current
            fail(where, "expected a dict")
        if _is_walked(current):
            if not node(value, _OBJ):
                fail(where, f"expected a {type(current).__name__}")
            register(value, current)
            attrs = _attributes(current)
            for k, v in value[_OBJ].items():
                restored = walk(attrs.get(k), v, f"{where}.{k}")
                if k in attrs and restored is attrs[k]:
                    continue
                try:
                    setattr(current, k, restored)
                except AttributeError:  # a frozen dataclass: its fields come from the same configuration
                    if attrs.get(k) != restored:
                        object.__setattr__(current, k, restored)
            return current
        fail(where, f"{type(current).__name__} cannot be restored")

    return walk(template, tree, type(template).__name__)


def _plain_like(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str, np.ndarray, np.generic, list, dict, tuple, np.random.Generator))
