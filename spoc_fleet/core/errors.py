"""One error type for bad user input, so every edge (CLI, agent, bridge) reports it the same way."""

from __future__ import annotations

from dataclasses import dataclass


class SpocInputError(ValueError):
    """Bad input from a user or a peer: names the field and what is allowed.

    The CLI turns it into a one-line message on stderr and exit status 2.
    """

    def __init__(self, field: str, problem: str, source: str | None = None):
        self.field = field
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {problem}")

    def __reduce__(self):  # so it crosses process boundaries (worker pools) intact
        return (type(self), (self.field, self.problem, self.source))


def from_pydantic(exc, source: str | None = None, prefix: str = "") -> SpocInputError:
    """Turn a pydantic ValidationError into a SpocInputError naming the first bad field."""
    errors = exc.errors()
    first = errors[0]
    parts = []
    for item in first.get("loc", ()):
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
    field = prefix + "".join(parts) if parts else (prefix.rstrip(".") or "(file)")
    msg = first.get("msg", "invalid")
    if first.get("type") == "extra_forbidden":
        msg = "unknown field (check the spelling against the documented schema)"
    elif "input" in first and first.get("type") not in ("missing",) and parts:  # a whole model's input says nothing
        msg = f"{msg} (got {first['input']!r})"
    more = f" (and {len(errors) - 1} more problem(s))" if len(errors) > 1 else ""
    return SpocInputError(field, msg + more, source)


def validate_file(model, data, schema: str, source: str | None, what: str = "file"):
    """The one way a file's content becomes a model: a table with the right schema tag, then pydantic."""
    from pydantic import ValidationError

    if not isinstance(data, dict):
        raise SpocInputError("(file)", f"a {what} is a table/object with \"schema\": \"{schema}\"", source)
    if "schema" not in data:
        raise SpocInputError("schema", f'missing; a {what} starts with schema = "{schema}"', source)
    from .schema import migrate  # an older version of the same format is read (core.schema says how)

    data = migrate(data, schema, source)
    if data["schema"] != schema:
        raise SpocInputError("schema", f"must be {schema!r} (got {data['schema']!r})", source)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise from_pydantic(exc, source) from None


class VehicleRefused(RuntimeError):
    """The flight controller refused a command (arm, mode change, take-off, offboard start).

    `result` is the command's result as MAVSDK/MAVLink name it (`COMMAND_DENIED`, `DENIED`), `reasons` the flight
    controller's own STATUSTEXTs that came with the refusal (ArduPilot: "Arm: BRAKE mode not armable"), so a
    coordinator reports the firmware's words, not a guess."""

    def __init__(self, action: str, result: str, reasons: tuple[str, ...] = ()):
        self.action, self.result, self.reasons = action, str(result), tuple(reasons)
        why = f" ({'; '.join(self.reasons)})" if self.reasons else ""
        super().__init__(f"{action} refused by the flight controller: {self.result}{why}")

    def __reduce__(self):
        return (type(self), (self.action, self.result, self.reasons))


class PreflightRefused(RuntimeError):
    """A copter is not fit to fly this genome (its parameters differ, or it is unhealthy); `problems` one line each.
    The CLI's exit status 3."""

    def __init__(self, text: str, problems: tuple[str, ...] = ()):
        super().__init__(text)
        self.problems = tuple(problems)

    def __reduce__(self):
        return (type(self), (str(self), self.problems))


@dataclass(frozen=True)
class FirmwareReport:
    """What one copter's flight controller says of itself where it does not match the file made for it."""

    copter_id: int
    firmware: str  # its own AUTOPILOT_VERSION as its agent read it ('4.7.0 dev (90700977)'; "" when it sent none)
    has_instead: dict[str, tuple[str, ...]]  # a name the file sets -> the spellings the flight controller has of it
    # (empty: it has the name in no spelling at all)


class FirmwareMismatch(PreflightRefused):
    """A copter's flight controller runs another firmware than its parameter file or bundle was made for: it lacks
    names the file sets (having another release's spellings of them, or none). `reports` carry each flight
    controller's own AUTOPILOT_VERSION and the names it has; the remedy is a file exported for exactly that firmware
    (`--pdef` its apm.pdef.xml). A PreflightRefused: exit 3, nothing leaves the ground."""

    def __init__(self, text: str, problems: tuple[str, ...] = (), reports: tuple[FirmwareReport, ...] = ()):
        super().__init__(text, problems)
        self.reports = tuple(reports)

    def __reduce__(self):
        return (type(self), (str(self), self.problems, self.reports))
