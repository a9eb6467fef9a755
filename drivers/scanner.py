"""The `Scanner` interface every backend implements, and the backend registry.

A backend is found by name (`"sim"`, `"hds7000"`, `"folder"`), so configuration
picks it and the daemon never imports a backend directly. Backends register a
factory; a package registers its backends when it is imported, and the
registry imports the package that provides a known name on first use.
"""

from __future__ import annotations

import abc
import importlib
import inspect
from collections.abc import Callable
from types import TracebackType
from typing import Any, Self

from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan


class Scanner(abc.ABC):
    """A terrestrial laser scanner, real or simulated.

    Use as a context manager: `with make_scanner("sim") as s: scan = s.scan()`.
    """

    @abc.abstractmethod
    def connect(self) -> None:
        """Open the link; idempotent."""

    @abc.abstractmethod
    def identify(self) -> str:
        """The instrument's model and serial number, as one line."""

    def status(self) -> dict[str, Any]:
        """What the instrument reports about itself (ready, temperature, ...)."""
        return {"ready": True}

    def configure(self, **settings: Any) -> None:  # noqa: B027 - optional hook
        """Change acquisition settings (step, window, quality)."""

    @abc.abstractmethod
    def scan(self) -> Scan:
        """Take one scan and return it complete, or raise a ScannerError."""

    def acknowledge(self, scan: Scan) -> None:  # noqa: B027 - optional hook
        """Told that `scan`, the last one `scan()` returned, is now kept for good.

        A backend that hands out something it must then give up (a file it
        moves away) does so here, not in `scan()`: a crash between the two then
        leaves the scan where it was, to be taken again, instead of losing it.
        """

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the link; idempotent."""

    def __enter__(self) -> Self:
        self.connect()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


ScannerFactory = Callable[..., Scanner]

_REGISTRY: dict[str, ScannerFactory] = {}
# Where a backend that is not yet registered lives; imported on first use so that
# `drivers` never imports `sim` at module import time.
_PROVIDERS: dict[str, str] = {
    "sim": "crackwatch.sim.backend",
    "hds7000": "crackwatch.drivers.hds7000.driver",
    "folder": "crackwatch.drivers.folder",
}


def register_backend(name: str, factory: ScannerFactory) -> None:
    """Make `factory(**options)` available as backend `name`."""
    _REGISTRY[name] = factory


def settings_factory(
    settings: Callable[..., Any], scanner: Callable[[Any], Scanner]
) -> ScannerFactory:
    """A backend factory whose keyword options (the configuration's keys) are the fields
    of the frozen dataclass `settings`: `scanner(settings(**options))`."""

    def factory(**options: Any) -> Scanner:
        return scanner(settings(**options))

    factory.__signature__ = inspect.signature(settings)  # type: ignore[attr-defined]
    return factory


def backend_names() -> list[str]:
    """Every backend name that can be asked for."""
    return sorted(set(_REGISTRY) | set(_PROVIDERS))


def _factory(name: str) -> ScannerFactory:
    if name not in _REGISTRY and name in _PROVIDERS:
        importlib.import_module(_PROVIDERS[name])
    try:
        return _REGISTRY[name]
    except KeyError:
        raise InputError(
            f"unknown scanner backend {name!r}; known: {', '.join(backend_names())}"
        ) from None


def backend_options(name: str) -> set[str]:
    """The option names backend `name` accepts (its factory's keyword parameters)."""
    parameters = inspect.signature(_factory(name)).parameters.values()
    return {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def required_backend_options(name: str) -> set[str]:
    """The options backend `name` cannot do without (keyword parameters with no default)."""
    parameters = inspect.signature(_factory(name)).parameters.values()
    return {
        p.name
        for p in parameters
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.default is p.empty
    }


def make_scanner(name: str, **options: Any) -> Scanner:
    """Build the backend called `name` with its options."""
    factory = _factory(name)
    unknown = set(options) - backend_options(name)
    if unknown:
        raise InputError(f"backend {name!r} has no option {sorted(unknown)[0]!r}")
    return factory(**options)
