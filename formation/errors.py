"""Exception hierarchy. Each type subclasses a built-in so callers can catch broadly.

The CLI maps every ``FormationError`` to a one-line message and an exit code; nothing else
in the package decides exit codes.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_FLIGHT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a Ctrl-C


class FormationError(Exception):
    """Base of every error this package raises on purpose."""

    exit_code = EXIT_BAD_INPUT


class ConfigError(FormationError, ValueError):
    """Bad user input: a scenario, gains file, model or policy file that cannot be used.

    ``source`` names the file, ``line`` the 1-based line where known, ``field`` the dotted
    path of the offending field where known. ``str()`` gives the one line the CLI prints.
    """

    def __init__(self, message: str, *, source: str | None = None, line: int | None = None,
                 field: str | None = None) -> None:
        # One line, whatever a library put in the text: the CLI promises exactly one.
        self.message = " ".join(str(message).split())
        self.source = source
        self.line = line
        self.field = field
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = ""
        if self.source:
            where = _printable(self.source)
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        # A field path is made of the user's own keys, which may hold newlines or control
        # characters: escape them so the message stays on one line.
        field = f"{_printable(self.field)}: " if self.field else ""
        return f"{where}{field}{self.message}"


def _printable(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class AirframeError(ConfigError):
    """An airframe cannot be loaded: unknown name, malformed XML, bad gains file."""


class PropertyBindingError(AirframeError, KeyError):
    """A JSBSim property the code reads or writes does not exist in the loaded model."""

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return ConfigError.__str__(self)


class LogWriterError(FormationError, OSError):
    """The flight log could not be written (its writer process failed, or the file system
    refused a chunk: a full disk); the message says why. ``result``: the run's
    :class:`~formation.orchestrator.RunResult` when the failure came at its end (the flight
    flew on unlogged, and its figures still hold)."""

    exit_code = EXIT_FLIGHT_FAILED
    result = None


class TrimError(FormationError, RuntimeError):
    """JSBSim (or our own trim) could not find an equilibrium for the requested condition."""

    exit_code = EXIT_BAD_INPUT


class ModelError(ConfigError):
    """A Dec-POMDP model or policy is malformed or inconsistent."""


class ControllerFailure(FormationError, RuntimeError):
    """A user controller (``type: python``) raised, or returned something the simulator cannot
    fly or log after a first step that could: the flight fails there, with the status
    ``controller_failed``, and its log and summary are kept (a lab debugging its controller
    wants the flight up to the failure). ``str()`` is one line: the agent, the time, what
    went wrong and where in the user's code; ``details`` the user's traceback, for the log.
    A ``close()`` that raised after the flight is recorded as one too (``time_s`` None), not
    raised: the flight it would fail has happened."""

    exit_code = EXIT_FLIGHT_FAILED

    def __init__(self, message: str, *, agent_id: int, time_s: float | None = None,
                 details: str = "") -> None:
        self.message = " ".join(str(message).split())
        self.agent_id = agent_id
        self.time_s = time_s
        self.details = details
        super().__init__(self.message)

    def __reduce__(self):  # keyword-only arguments: the default pickling cannot rebuild it
        return (_controller_failure, (self.message, self.agent_id, self.time_s, self.details))


class ControllerOutputError(ConfigError, TypeError):
    """A user controller's (``type: python``) first step returned something the simulator
    cannot fly or log: bad input, named at the scenario's ``factory``, found once the run has
    started. The log open by then ends with the status ``crashed``; ``formation run`` deletes
    it, as it writes nothing for any other bad input."""


def _controller_failure(message: str, agent_id: int, time_s: float,
                        details: str) -> ControllerFailure:
    return ControllerFailure(message, agent_id=agent_id, time_s=time_s, details=details)
