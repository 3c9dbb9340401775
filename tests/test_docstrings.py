"""Every module and every public name of ccb, ccb.systems, ccb.diagrams and ccb.models has
its own docstring (issue 6).

A public name is a module-level function or class defined in that module (``__module__`` is
the module) whose name does not start with ``_``, plus the public methods, static and class
methods and properties in such a class's own ``__dict__`` (dunders excluded; members that
dataclasses, named tuples and enums generate are not functions and are not collected). Only
the object's own ``__doc__`` counts: a docstring inherited from a (Drake) base class, or the
``Name(field, ...)`` signature a dataclass or named tuple writes for a class without one,
does not.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
import re

PACKAGES = ("ccb", "ccb.systems", "ccb.diagrams", "ccb.models")


def _modules():
    """Every module of PACKAGES, each package first, in a deterministic order."""
    found = {}
    for name in PACKAGES:
        package = importlib.import_module(name)
        found[name] = package
        for info in pkgutil.walk_packages(package.__path__, name + "."):
            found[info.name] = importlib.import_module(info.name)
    return [found[name] for name in sorted(found)]


def _unwrap(obj):
    """The function behind a static or class method, a property or a cached property;
    ``obj`` itself otherwise."""
    if isinstance(obj, (staticmethod, classmethod)):
        return obj.__func__
    if isinstance(obj, property):
        return obj.fget
    if isinstance(obj, functools.cached_property):
        return obj.func
    return obj


def _own_doc(obj) -> str | None:
    """The docstring ``obj`` itself carries (unwrapping static/class methods, properties and
    caches); None for a class without one, even if a base class or a generated signature
    would supply it."""
    obj = _unwrap(obj)
    if inspect.isclass(obj):
        doc = obj.__dict__.get("__doc__")
        if doc and re.fullmatch(rf"{re.escape(obj.__name__)}\(.*\)", doc.strip(), re.S):
            return None  # dataclasses.dataclass / namedtuple's generated signature
        return doc
    return getattr(obj, "__doc__", None)


def _is_member(obj, module_name: str) -> bool:
    """True for a function-like class attribute written in ``module_name``."""
    target = _unwrap(obj)
    if target is obj and not inspect.isfunction(obj):
        return False
    return target is not None and getattr(target, "__module__", None) == module_name


def _public_names(module):
    """(qualified name, object) for every public name ``module`` defines."""
    out = []

    def visit_class(cls, prefix: str) -> None:
        out.append((prefix, cls))
        for attr, value in vars(cls).items():
            if attr.startswith("_"):
                continue
            qualname = f"{prefix}.{attr}"
            if inspect.isclass(value) and value.__module__ == module.__name__:
                if value.__qualname__ == f"{cls.__qualname__}.{attr}":
                    visit_class(value, qualname)
            elif _is_member(value, module.__name__):
                out.append((qualname, value))

    for attr, value in vars(module).items():
        if attr.startswith("_") or getattr(value, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(value):
            if value.__qualname__ == attr:  # not an alias of another class
                visit_class(value, f"{module.__name__}:{attr}")
        elif inspect.isroutine(inspect.unwrap(value)):
            out.append((f"{module.__name__}:{attr}", value))
    return out


def _has_doc(obj) -> bool:
    """True when ``obj`` carries a non-empty docstring of its own."""
    doc = _own_doc(obj)
    return bool(doc and inspect.cleandoc(doc).strip())


MODULES = _modules()
NAMES = dict(name for module in MODULES for name in _public_names(module))


def test_walk_found_the_packages():
    names = {module.__name__ for module in MODULES}
    assert set(PACKAGES) <= names
    assert {"ccb.basis", "ccb.diagrams.station", "ccb.models.furniture"} <= names
    assert "ccb.basis:CausalControlBasis" in NAMES


def test_every_module_has_a_docstring():
    missing = [m.__name__ for m in MODULES if not (m.__doc__ and m.__doc__.strip())]
    assert not missing, "modules without a docstring:\n  " + "\n  ".join(missing)


def test_every_public_name_has_a_docstring():
    missing = sorted(n for n, obj in NAMES.items() if not _has_doc(obj))
    assert not missing, f"{len(missing)} public names without a docstring:\n  " + "\n  ".join(
        missing
    )
