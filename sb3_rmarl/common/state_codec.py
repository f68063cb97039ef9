"""Plain program state as JSON plus named arrays: what run-state checkpoints are made of.

:class:`StateEncoder` turns nested Python / NumPy values (numbers, strings, lists, dicts, tuples,
arrays, NumPy scalars, ``numpy.random.Generator``) into a JSON-clean tree; arrays go aside into
``encoder.arrays`` (written as one ``.npz``) and are referenced from the tree. :class:`StateDecoder`
rebuilds the values from the tree and the arrays. Nothing is unpickled: the decoder only creates
arrays read with ``allow_pickle=False``, Python scalars, tuples and NumPy bit generators of a fixed list.

Markers in the tree (dict keys starting with ``"__"`` are reserved for them):

- ``{"__array__": key}``: ``arrays[key]``; two references to one array object stay one object.
- ``{"__numpy_scalar__": dtype, "value": v}``: a NumPy scalar of that dtype (``float32`` stays ``float32``).
- ``{"__tuple__": [...]}``: a tuple.
- ``{"__generator__": state}``: a ``numpy.random.Generator`` with this bit-generator state.
- ``{"__ref__": index}``: ``references[index]``, an object of the caller's (e.g. an mpe2 entity).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

# the bit generators numpy ships; a run state naming another one is refused
_BIT_GENERATORS = ("MT19937", "PCG64", "PCG64DXSM", "Philox", "SFC64")


class StateEncoder:
    """Encode plain state into a JSON tree and an array dict (see module doc).

    :param references: objects that are encoded by their index in this sequence (``{"__ref__": i}``),
        e.g. the entities of an mpe2 world, which other entities point to.
    """

    def __init__(self, references: Sequence[Any] = ()):
        self.arrays: dict[str, np.ndarray] = {}
        self._array_keys: dict[int, str] = {}
        # ids identify array objects only while the objects live: keep every encoded one alive
        self._encoded_arrays: list[np.ndarray] = []
        self.references = {id(obj): index for index, obj in enumerate(references)}

    def with_references(self, references: Sequence[Any]) -> StateEncoder:
        """This encoder (same array store) with another set of referenced objects."""
        self.references = {id(obj): index for index, obj in enumerate(references)}
        return self

    def encode(self, value: Any, where: str) -> Any:
        """The JSON form of ``value``; ``where`` names it in the ``ValueError`` for an unsupported type."""
        if value is None or isinstance(value, (bool, int, float, str)):
            return value  # json writes floats with repr: they read back bit-identical (NaN and inf too)
        if isinstance(value, np.ndarray):
            if value.dtype.hasobject:
                raise ValueError(f"{where} is an object array, which a run state cannot hold")
            key = self._array_keys.get(id(value))
            if key is None:
                key = f"a{len(self.arrays)}"
                self._array_keys[id(value)] = key
                self._encoded_arrays.append(value)
                self.arrays[key] = value.copy()
            return {"__array__": key}
        if isinstance(value, np.generic):
            return {"__numpy_scalar__": value.dtype.str, "value": value.item()}
        if isinstance(value, np.random.Generator):
            return {"__generator__": self.encode(value.bit_generator.state, f"{where}.bit_generator")}
        if id(value) in self.references:
            return {"__ref__": self.references[id(value)]}
        if isinstance(value, tuple):
            return {"__tuple__": [self.encode(item, f"{where}[{i}]") for i, item in enumerate(value)]}
        if isinstance(value, list):
            return [self.encode(item, f"{where}[{i}]") for i, item in enumerate(value)]
        if isinstance(value, dict):
            encoded = {}
            for key, item in value.items():
                if not isinstance(key, str) or key.startswith("__"):
                    raise ValueError(f"{where} has the key {key!r}; a run state needs string keys not starting '__'")
                encoded[key] = self.encode(item, f"{where}[{key!r}]")
            return encoded
        raise ValueError(f"{where} is a {type(value).__name__}, which a run state cannot hold")


class StateDecoder:
    """Rebuild values encoded by :class:`StateEncoder`.

    :param arrays: the arrays (e.g. an ``np.load(..., allow_pickle=False)`` archive).
    :param source: names the file in error messages.
    :param references: the objects ``{"__ref__": i}`` stands for.
    """

    def __init__(self, arrays: Mapping[str, np.ndarray], source: str, references: Sequence[Any] = ()):
        self.arrays, self.source, self.references = arrays, source, references
        self._decoded_arrays: dict[str, np.ndarray] = {}

    def with_references(self, references: Sequence[Any]) -> StateDecoder:
        self.references = references
        return self

    def _error(self, where: str, problem: str) -> ValueError:
        return ValueError(f"run state {self.source!r}: {where} {problem}")

    def decode(self, value: Any, where: str) -> Any:
        if isinstance(value, list):
            return [self.decode(item, f"{where}[{i}]") for i, item in enumerate(value)]
        if not isinstance(value, dict):
            return value
        if "__array__" in value:
            return self._array(value["__array__"], where)
        if "__numpy_scalar__" in value:
            dtype = np.dtype(value["__numpy_scalar__"]) if isinstance(value["__numpy_scalar__"], str) else None
            if dtype is None or dtype.kind not in "biufc":
                raise self._error(where, f"has an unsupported scalar type {value['__numpy_scalar__']!r}")
            return dtype.type(value["value"])
        if "__tuple__" in value:
            return tuple(self.decode(value["__tuple__"], where))
        if "__generator__" in value:
            generator = np.random.Generator(self._bit_generator(value["__generator__"], where))
            set_generator_state(generator, self.decode(value["__generator__"], where), where, self.source)
            return generator
        if "__ref__" in value:
            index = value["__ref__"]
            if not (isinstance(index, int) and 0 <= index < len(self.references)):
                raise self._error(where, f"refers to object {index!r}, out of {len(self.references)}")
            return self.references[index]
        return {key: self.decode(item, f"{where}[{key!r}]") for key, item in value.items()}

    def _array(self, key: Any, where: str) -> np.ndarray:
        if key not in self._decoded_arrays:  # one object per key: aliasing as it was saved
            if not isinstance(key, str) or key not in self.arrays:
                raise self._error(where, f"refers to the array {key!r}, which the array file lacks")
            self._decoded_arrays[key] = np.array(self.arrays[key])  # a writable copy
        return self._decoded_arrays[key]

    def _bit_generator(self, state: Any, where: str) -> np.random.BitGenerator:
        name = state.get("bit_generator") if isinstance(state, dict) else None
        if name not in _BIT_GENERATORS:
            raise self._error(where, f"names the unknown bit generator {name!r}")
        return getattr(np.random, name)()

    def assign(self, obj: Any, name: str, encoded: Any, where: str) -> None:
        """``setattr(obj, name, decoded)``, but a Generator already there gets the saved state in place.

        In place, because several objects may share one generator (restoring copies would split it).
        """
        current = getattr(obj, name, None)
        if isinstance(encoded, dict) and "__generator__" in encoded and isinstance(current, np.random.Generator):
            saved = self.decode(encoded["__generator__"], where)
            if current.bit_generator.state.get("bit_generator") != saved.get("bit_generator"):
                setattr(obj, name, self.decode(encoded, where))
            else:
                set_generator_state(current, saved, where, self.source)
        else:
            setattr(obj, name, self.decode(encoded, where))


def set_generator_state(generator: np.random.Generator, state: Any, where: str, source: str) -> None:
    """Give ``generator`` a saved bit-generator state; ``ValueError`` naming ``where`` if it does not fit."""
    try:
        generator.bit_generator.state = state
    except (TypeError, ValueError, KeyError) as error:
        raise ValueError(f"run state {source!r}: {where} holds an invalid generator state: {error}") from None
