"""Errors that the CLI turns into one clean line and a non-zero exit (never a traceback)."""


class PhotonbenchError(ValueError):
    """Base class: bad input or an unsupported scene; the message is shown to the user as is."""


class SceneError(PhotonbenchError):
    """A scene that cannot be loaded or converted (missing file, unsupported plugin, bad data)."""


class UnknownNameError(PhotonbenchError):
    """An unknown strategy, layout, device, scene or metric name."""


def check_params(cls, given: dict | None, what: str = "") -> dict:
    """A copy of `given`, the parameters of dataclass `cls`: unknown keys are an error that
    lists the known ones, never silently ignored."""
    from dataclasses import fields
    d = dict(given or {})
    known = [f.name for f in fields(cls)]
    extra = sorted(set(d) - set(known))
    if extra:
        raise PhotonbenchError(f"{what + ': ' if what else ''}unknown parameter(s) {', '.join(extra)} "
                               f"(known: {', '.join(known) or 'none'})")
    return d


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def check_bool(name: str, value) -> bool:
    """A true/false parameter: a TOML boolean, 0 or 1, or a command line's word for one
    ("true", "false", "1", "0", "yes", "no", "on", "off"); else a one-line ValueError."""
    if isinstance(value, str) and value.strip().lower() in _TRUE + _FALSE:
        return value.strip().lower() in _TRUE
    if value in (True, False, 0, 1) and not isinstance(value, float):
        return bool(value)
    raise ValueError(f"{name} must be true or false (got {value!r})")


def unknown(kind: str, name: str, known) -> UnknownNameError:
    """pbrt-v4 style: '"foo": strategy unknown.' plus the list of known names."""
    return UnknownNameError(f'"{name}": {kind} unknown (known: {", ".join(sorted(known))})')
