"""``formation solve``: plan a Dec-POMDP policy and optionally write it as a policy file.

    formation solve MODEL --horizon H --solver NAME [--discount G] [--restarts K] [--seed S]
                    [--out POLICY.json] [--json] [--agents N] [--time-limit SECONDS]
                    [--no-progress]

MODEL is a ``.dpomdp`` file, a native model file (whatever ``dpomdp_io.load_model`` reads),
or a builder name (``detached``, ``hybrid``) built for ``--agents N`` agents.
``--horizon inf`` goes with ``--solver stationary`` only. Values are reported with the discount
applied (first reward undiscounted) and as the plain sum MADP's JESP/brute force print.

A first SIGINT (Ctrl-C) or SIGTERM during a jesp, dp-jesp, exact or stationary solve acts as the
time limit running out then: the solver stops at its next check (a restart under way is
dropped) and the best policy found so far is reported and written as a time-limited solve's
is, with one line on stderr saying so; the exit code is 130, an interrupted ``formation run``'s.
Interrupted before any policy was found, it ends with one line and writes nothing. A second
signal ends it at once (exit 130, nothing written). On a terminal, stderr shows a line of
progress (restart, search nodes, best value so far).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path

from formation.errors import EXIT_INTERRUPTED, EXIT_OK, ConfigError, ModelError

SOLVERS = ("brute-force", "jesp", "dp-jesp", "exact", "stationary")
BUILDERS = ("detached", "hybrid")
ON_DEMAND_FROM = 4   # agents from which the hybrid model's transition is computed on demand


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL",
                        help="a .dpomdp file, a native model file, or a builder name "
                             f"({', '.join(BUILDERS)})")
    parser.add_argument("--horizon", required=True, metavar="H",
                        help="number of decisions, or 'inf' (stationary solver)")
    parser.add_argument("--solver", required=True, choices=SOLVERS,
                        help="brute-force: every joint policy (tiny models only); jesp, "
                        "dp-jesp: best response per agent in turn, from random starts (a "
                        "local optimum); exact: proven optimal, or flagged not; "
                        "stationary: per agent an initial action and a map from the last "
                        "observation to an action (--horizon inf)")
    parser.add_argument("--discount", type=float, default=None, metavar="G",
                        help="override the model's discount")
    parser.add_argument("--restarts", type=int, default=10, metavar="K",
                        help="random restarts (JESP, DP-JESP, the exact solver's incumbent, "
                             "stationary local search); default 10")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="seed of the random restarts (same seed, same policy); "
                        "default 0")
    parser.add_argument("--out", type=Path, default=None, metavar="POLICY.json",
                        help="write the policy file here")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--agents", type=int, default=None, metavar="N",
                        help="number of agents for a builder model (default 3)")
    parser.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                        help="exact solver: start no DP-JESP restart and no search step "
                             "after this long (result flagged optimal=false, with the root's "
                             "upper bound when it was computed); jesp, dp-jesp: start no "
                             "restart after this long (the first always runs; 'restarts' in "
                             "--json says how many did); refused for brute-force, stationary. "
                             "A Ctrl-C (SIGINT) or SIGTERM does the same for jesp, dp-jesp, "
                             "exact and stationary at that moment, exit 130")
    parser.add_argument("--no-progress", action="store_true",
                        help="no progress line (shown on a terminal's stderr only)")


def load_model_spec(spec: str, agents: int | None):
    """Builder name or file -> validated DecPOMDP."""
    if spec in BUILDERS:
        from formation.decpomdp import builders
        n = 3 if agents is None else agents
        if n < 2:
            raise ConfigError(f"--agents must be at least 2, not {n}", field="agents")
        if spec == "hybrid" and n >= ON_DEMAND_FROM:
            # 27^N joint actions: dense T is 272 MB at N = 4 and 7.3 GB at N = 5, so keep the
            # builder's factors and compute T_a when a solver asks for it
            from formation.decpomdp.ondemand import from_factored
            return from_factored(builders.hybrid_factored(n))
        return getattr(builders, spec)(n)
    if agents is not None:
        raise ConfigError("--agents applies to builder models only", field="agents")
    path = Path(spec)
    if not path.exists():
        hint = ("; a builder's size is --agents N" if spec.partition(":")[0] in BUILDERS
                else "")
        raise ModelError(f"no such model file or builder (builders: {', '.join(BUILDERS)}{hint})",
                         source=spec)
    if path.suffix not in (".dpomdp", ".npz"):
        # load_model's own text suggests 'hybrid:n_agents=3', which this CLI refuses
        raise ModelError("unknown model file type (expected a .dpomdp or .npz file, or a "
                         f"builder name: {', '.join(BUILDERS)}, sized with --agents N)",
                         source=spec)
    from formation.decpomdp import dpomdp_io
    if path.suffix == ".npz":
        # save_native(hybrid_factored(N)) keeps T factored; load_model builds it densely, which
        # for N = 5 (6.84 GiB) was refused with a hint at a Python function, and for N = 4 held
        # 272 MB: such a file is solved on demand from the size the builder's model is
        try:
            factored = dpomdp_io.load_native_factored(spec)
        except ModelError:
            factored = None   # a dense file, or a broken one: load_model says which
        if factored is not None and len(factored.agent_names) >= ON_DEMAND_FROM:
            from formation.decpomdp.ondemand import from_factored
            return from_factored(factored)
    return dpomdp_io.load_model(spec)


def _parse_horizon(text: str, solver: str) -> int | None:
    if text.strip().lower() in ("inf", "infinite"):
        if solver != "stationary":
            raise ConfigError(f"--horizon inf needs --solver stationary, not {solver}", field="horizon")
        return None
    try:
        h = int(text)
    except ValueError:
        raise ConfigError(f"--horizon must be a positive integer or 'inf', not {text!r}",
                          field="horizon") from None
    if h < 1:
        raise ConfigError(f"--horizon must be at least 1, not {h}", field="horizon")
    if solver == "stationary":
        raise ConfigError("--solver stationary plans for the infinite horizon: pass --horizon inf",
                          field="horizon")
    return h


def _check_out(out: Path, model_spec: str) -> None:
    """Refuse an output path that cannot be written before spending time on the solve: nor
    a device, a pipe, or the model file solved (``--out m.dpomdp`` replaced it)."""
    from formation.outputs import check_output_file

    inputs = [] if model_spec in BUILDERS else [(Path(model_spec), "the model solved")]
    try:
        check_output_file(out, None, inputs)
    except ConfigError as exc:
        raise ConfigError(f"cannot write policy: {exc.message}", source=str(out)) from None
    try:
        if not out.parent.is_dir():
            raise ConfigError(f"cannot write policy: no such directory {str(out.parent)!r}",
                              source=str(out))
        # the policy is written as a temp file beside it and renamed: unchecked, a folder this
        # user may not write was found only after the solve, which was lost with its value
        if not os.access(out.parent, os.W_OK | os.X_OK):
            raise ConfigError(f"cannot write policy: the directory {str(out.parent)!r} is not "
                              "writable", source=str(out))
    except OSError as exc:  # e.g. a name too long: stat() itself fails
        raise ConfigError(f"cannot write policy: {exc.strerror or exc}",
                          source=str(out)) from None


# Values and the exact solver's bounds are sums of up to a horizon's rewards, and bounds add
# a few such sums: a model whose largest possible value is beyond this reported inf, and a
# policy file that its own loader refused.
MAX_VALUE_MAGNITUDE = 1e300


def _check_value_range(model, horizon: int | None, discount: float) -> None:
    import numpy as np

    r_max = float(np.max(np.abs(model.reward))) if np.size(model.reward) else 0.0
    if horizon is None:
        if discount >= 1.0:
            return  # no value at all: the stationary solver refuses it in its own words
        steps = 1.0 / (1.0 - discount)
    elif discount >= 1.0:
        steps = float(horizon)
    else:
        steps = (1.0 - discount ** horizon) / (1.0 - discount)
    if r_max * steps > MAX_VALUE_MAGNITUDE:  # (inf * 0 is nan: all-zero rewards pass)
        over = "the infinite horizon" if horizon is None else f"{horizon} steps"
        raise ModelError(f"rewards up to {r_max:.3g} in magnitude over {over} give values "
                         f"beyond {MAX_VALUE_MAGNITUDE:g}, which doubles do not sum "
                         "reliably: scale the rewards down",
                         source=str(getattr(model, "metadata", {}).get("source", model.name)))


def solve(model, solver: str, horizon: int | None, discount: float | None, restarts: int,
          seed: int, time_limit_s: float | None = None, stop=None, progress=None):
    """``stop`` (a :class:`formation.signals.StopFlag`) set during the solve acts as the time
    limit running out then (brute-force does not poll it); ``progress`` takes a line of where
    the solver is."""
    from formation.decpomdp.solvers import brute_force, dp_jesp, exact, jesp_exhaustive, stationary
    if restarts < 1:
        raise ConfigError(f"--restarts must be at least 1, not {restarts}", field="restarts")
    if seed < 0:   # numpy's generators take non-negative seeds only
        raise ConfigError(f"--seed must be a non-negative integer, not {seed}", field="seed")
    if time_limit_s is not None and not time_limit_s > 0.0:
        raise ConfigError(f"--time-limit must be a positive number of seconds, not "
                          f"{time_limit_s}", field="time-limit")
    if time_limit_s is not None and solver in ("brute-force", "stationary"):
        # neither can stop early with a usable answer; a limit taken and then ignored let an
        # hour-long run pass for a bounded one
        raise ConfigError(f"--time-limit applies to the exact, jesp and dp-jesp solvers, not "
                          f"{solver}", field="time-limit")
    _check_value_range(model, horizon, model.discount if discount is None else discount)
    deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
    if solver == "brute-force":
        return brute_force(model, horizon, discount)
    if solver == "jesp":
        return jesp_exhaustive(model, horizon, discount, restarts=restarts, seed=seed,
                               deadline=deadline, stop=stop, progress=progress)
    if solver == "dp-jesp":
        return dp_jesp(model, horizon, discount, restarts=restarts, seed=seed, deadline=deadline,
                       stop=stop, progress=progress)
    if solver == "exact":
        return exact(model, horizon, discount, restarts=restarts, seed=seed,
                     time_limit_s=time_limit_s, stop=stop, progress=progress)
    return stationary(model, discount, restarts=restarts, seed=seed, stop=stop,
                      progress=progress)


class _Progress:
    """One line on stderr, rewritten in place (``formation run``'s progress bar does the same),
    at most every ``every_s`` seconds; :meth:`close` shows the last one and ends the line."""

    def __init__(self, stream=None, every_s: float = 0.2) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.every_s = every_s
        self.last = -math.inf
        self.width = 0
        self.pending: str | None = None

    def __call__(self, text: str) -> None:
        self.pending = text
        if time.perf_counter() - self.last >= self.every_s:
            self._show()

    def _show(self) -> None:
        text, self.pending = self.pending, None
        self.last = time.perf_counter()
        self._write("\r" + text.ljust(self.width))
        self.width = len(text)

    def close(self) -> None:
        if self.pending is not None:
            self._show()
        if self.width:
            self._write("\n")
            self.width = 0

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):   # the terminal went away: progress only told of work
            pass


def _interrupted_line(signal_name: str, result, requested_restarts: int) -> str:
    """What a solve stopped by a signal kept, in one line for stderr."""
    kept = []
    restarts = result.extras.get("restarts")
    if isinstance(restarts, int) and result.solver != "exact":
        kept.append(f"{restarts} of {max(1, requested_restarts)} restarts")
    if result.extras.get("optimal") is False:
        kept.append("not proven optimal")
    if result.extras.get("exhaustive") is False and restarts is None:
        kept.append(f"{result.extras.get('evaluations')} maps valued, not all")
    return (f"formation solve: interrupted by {signal_name}: the best policy found so far"
            + (f" ({', '.join(kept)})" if kept else ""))


def execute(args: argparse.Namespace) -> int:
    started = time.perf_counter()
    horizon = _parse_horizon(args.horizon, args.solver)
    if args.out is not None:
        _check_out(args.out, args.model)
    model = load_model_spec(args.model, args.agents)
    loaded = time.perf_counter()
    from formation.decpomdp.solvers.base import SolverInterrupted
    from formation.signals import StopThenInterrupt, signals_to_flag

    stop = StopThenInterrupt()
    progress = (_Progress() if not getattr(args, "no_progress", False) and sys.stderr.isatty()
                else None)
    # a first signal stops the solver at its next check, a second raises KeyboardInterrupt;
    # brute force polls nothing, and a Ctrl-C ends it at once as before
    polls = args.solver != "brute-force"
    try:
        with signals_to_flag(stop) if polls else contextlib.nullcontext():
            result = solve(model, args.solver, horizon, args.discount, args.restarts,
                           args.seed, args.time_limit, stop=stop, progress=progress)
    except SolverInterrupted as exc:
        if progress is not None:
            progress.close()
        print(f"formation solve: interrupted by {stop.signal_name} before any policy was "
              f"found ({exc}); nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if progress is not None:
            progress.close()
    if stop.is_set():
        print(_interrupted_line(stop.signal_name, result, args.restarts), file=sys.stderr)
    if args.out is not None:
        from formation.decpomdp.policy import save_result
        try:
            save_result(args.out, model, result)
        except OSError as exc:
            raise ConfigError(f"cannot write policy: {exc.strerror or exc}", source=str(args.out)) from exc
    out = {"model": model.name, "n_agents": model.n_agents, **result.as_dict(),
           "load_s": loaded - started, "total_s": time.perf_counter() - started,
           "policy_file": None if args.out is None else str(args.out)}
    if args.json:
        print(json.dumps(out, default=_jsonable))
    else:
        h = "inf" if result.horizon is None else result.horizon
        und = "n/a" if result.value_undiscounted is None else f"{result.value_undiscounted:.6g}"
        # a search cut short must not read like a proven optimum (--json has the flag)
        proven = ""
        if result.extras.get("optimal") is False:
            ub = result.extras.get("upper_bound")
            why = "interrupted" if stop.is_set() else "time limit"
            proven = (f" not proven optimal ({why}; upper bound "
                      f"{'n/a' if ub is None else format(ub, '.6g')})")
        print(f"{model.name}: {result.solver} h={h} discount={result.discount:g} "
              f"value={result.value:.6g} undiscounted={und} time={result.time_s:.3f}s{proven}"
              + (f" -> {args.out}" if args.out else ""))
    sys.stdout.flush()
    return EXIT_INTERRUPTED if stop.is_set() else EXIT_OK


def _jsonable(x):
    try:
        import numpy as np
        if isinstance(x, np.generic):
            return x.item()
        if isinstance(x, np.ndarray):
            return x.tolist()
    except ImportError:   # pragma: no cover
        pass
    return str(x)
