"""The controller section of a scenario (``agents[].controller``) and the controller factory.

A discriminated union on ``type``:

- ``pid``: the hybrid controller with its Dec-POMDP branch off (navigation + two PIDs, plus the
  slow-reference orbit).
- ``hybrid``: the seed's switching controller (§3.4, Fig. 3.3); needs ``policy``, the path of a
  ``formation-policy/1`` JSON file for the 27-action, 8-observation hybrid model.
- ``decpomdp``: the detached controller (§3.3, eqs 3.2-3.3); needs ``policy`` for the
  2-action, 4-observation detached model.
- ``python``: a controller of the user's own, built by the ``factory`` it names
  (formation.control.plugin).

Gains come from the airframe's gains file; a scenario may override single fields per channel
(``speed:`` / ``turn:``). Default base values below cite their source in the seed.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, Optional, Sequence, Union

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator

from formation.errors import ConfigError
from formation.interfaces import FlightLimits, PIDGains

if TYPE_CHECKING:
    from formation.interfaces import Controller

HYBRID_N_ACTIONS = 27
HYBRID_N_OBSERVATIONS = 8
DETACHED_N_ACTIONS = 2
DETACHED_N_OBSERVATIONS = 4


# Booleans are StrictBool: pydantic's bool also takes the texts "no", "off", "t" and the
# numbers 0, 1, 1.0, mistakes in a file as a quoted number is one where a number belongs
# (formation.scenario._check_numbers_are_numbers), and the JSON Schema says "type": "boolean".
# YAML's true and false (and YAML 1.1's yes, no, on, off) are read as booleans.
class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GainOverrides(_Strict):
    """Fields replacing the airframe's gains for one channel; unset fields keep the file's."""

    kp: Optional[float] = None
    ki: Optional[float] = None
    kd: Optional[float] = None
    n_f: Optional[float] = Field(default=None, gt=0.0)
    output_min: Optional[float] = None
    output_max: Optional[float] = None

    def apply(self, base: PIDGains) -> PIDGains:
        changes = {k: v for k, v in self.model_dump().items() if v is not None}
        return dataclasses.replace(base, **changes) if changes else base


class OrbitConfig(_Strict):
    """What to do when the formation point moves slower than the airframe can fly (§5 of the
    model notes: the seed's step reference starts at 2 m/s, a Ranger stalls near 10 m/s).

    The agent orbits its moving formation point at ``airspeed_min + airspeed_margin_mps`` and a
    turn rate of ``turn_rate_fraction * turn_rate_max``, i.e. at radius R = v / omega. The
    commands blend linearly from pure orbit to pure tracking while the point's speed rises from
    the orbit airspeed to the orbit airspeed + ``blend_band_mps``.
    """

    enabled: StrictBool = True
    airspeed_margin_mps: float = Field(default=0.5, ge=0.0)
    turn_rate_fraction: float = Field(default=0.5, gt=0.0, le=1.0)
    blend_band_mps: float = Field(default=1.5, gt=0.0)
    # Vector-field convergence: desired course offset atan(k (rho - R) / R) toward the circle.
    convergence_gain: float = Field(default=1.0, gt=0.0)
    # Turn rate per radian of course error, on top of the orbit's feed-forward turn rate.
    heading_gain_per_s: float = Field(default=1.0, gt=0.0)
    direction: Literal["clockwise", "counterclockwise"] = "clockwise"


class _TrackingConfig(_Strict):
    speed: Optional[GainOverrides] = None
    turn: Optional[GainOverrides] = None
    orbit: OrbitConfig = OrbitConfig()
    # Project extension of Algorithm 2, 0 = the seed's heading error exactly. Within this
    # distance of the point the bearing-to-point term fades out linearly. The seed's term swings
    # by up to +-pi/2 over a few metres around the point (and randomly under GPS noise), which
    # makes an agent weave about its point for ever (tests/test_control_hybrid.py shows a
    # kinematic aircraft still 2-4 m off after 120 s with 0, < 0.1 m after 60 s with 10 m).
    heading_blend_m: float = Field(default=10.0, ge=0.0)
    # Project extension of Algorithm 2, 0 = the seed's. On the e_d <= 0 branch the seed flies
    # the reference heading only, so an agent whose point is abeam (e.g. just after a formation
    # change) does not move sideways: in time_varying_hybrid_vertical.yaml agent 3 stayed 30 m
    # off for > 10 s. This adds atan(cross-track / lookahead) there (at most pi/2: no spinning).
    abeam_lookahead_m: float = Field(default=20.0, ge=0.0)
    # Algorithm 2's last branch reports a collision (z = 0) when the agent is within eps_p of the
    # *virtual* leader. True = the seed. False: 1/2 instead (the model's state 0 is about pairs
    # of agents); for scenarios whose agents must pass the reference point to reach their points.
    reference_is_obstacle: StrictBool = True
    # Project extension, 0 = the seed. Collision observation z = 0 also when the straight-line
    # closest approach to a neighbour (own inertial velocity, the neighbour's radio velocity)
    # within this horizon is <= eps_p. The seed's "distance <= eps_p now" fires ~0.4 s before
    # two agents meet in the time-varying swap, far too late for an aircraft (docs/controllers.md).
    collision_lookahead_s: float = Field(default=0.0, ge=0.0, le=30.0)
    # Project extension, false = the seed. Feed-forward of the main point's exact velocity
    # (FormationTargets.main_velocity_ned_mps): the speed command is |v_point| + PID_v(e_d)
    # instead of v_r + PID_v(e_d), and e_psi's reference term uses the point's course instead of
    # psi_r. In a turning formation the points off the reference track fly faster or slower
    # than v_r (v_r + omega_r x f_i) and on another course; without this the PIDs need a
    # standing error to supply the difference (sine_hybrid: 1.4 m).
    feed_forward: StrictBool = False
    # Project extension, 0 = off (the behaviour before it). With feed_forward, the speed
    # feed-forward becomes the *airspeed* that gives the point's ground velocity in the wind the
    # agent estimates, |v_point - w|, instead of the point's ground speed |v_point|: a head- or
    # tailwind gust otherwise needs a standing along-track error to supply the difference (the
    # speed PID is P+D on position: 5 m per 1 m/s of wind at kp 0.2). w = horizontal ground
    # velocity - airspeed along the heading (sideslip neglected), low-passed with this time
    # constant [s] against GPS velocity noise; MIL-F-8785C gusts at 100 m AGL have time
    # constants L_u / V ~ 14 s (docs/controllers.md "Turbulence").
    wind_estimate_time_constant_s: float = Field(default=0.0, ge=0.0)


class PidControllerConfig(_TrackingConfig):
    type: Literal["pid"]


class HybridControllerConfig(_TrackingConfig):
    type: Literal["hybrid"]
    policy: Path
    # One Dec-POMDP decision per second: long enough for an action (1 m/s^2, 0.063 rad/s^2)
    # to change speed by ~1 m/s and turn rate by ~0.06 rad/s, i.e. to move the fleet's state
    # as the transition model assumes, short enough to react within a few metres of eps_p.
    decision_period_s: float = Field(default=1.0, gt=0.0)
    alpha_v_base_mps2: float = Field(default=1.0, ge=0.0)                # seed §4.2.1
    alpha_w_base_rps2: float = Field(default=2.0 * math.pi / 100.0, ge=0.0)  # seed §4.2.1
    alpha_d_base_mps2: float = Field(default=0.5, ge=0.0)                # seed §4.2.1
    # Bumpless hand-back: the difference between the last Dec-POMDP command and the PID's
    # fades out with this time constant.
    handback_time_constant_s: float = Field(default=2.0, gt=0.0)
    # How an action's accelerations are applied (docs/controllers.md "Collision avoidance").
    # absolute (the seed): +alpha_v faster, +alpha_w turn right, +alpha_d climb.
    # threat_relative: each non-zero component acts *away* from the most dangerous neighbour
    # (the policy picks which channels evade, the geometry picks the direction): alpha_v opens
    # the along-track gap, alpha_w turns away from the neighbour's bearing, alpha_d separates
    # vertically with the lower agent id climbing and the other descending (two agents never
    # choose the same vertical direction), until vertical_separation_m is reached; a zero
    # alpha_w relaxes the turn rate to omega_r instead of holding a turn into the threat.
    action_frame: Literal["absolute", "threat_relative"] = "absolute"
    # seed: the alpha_*_base values above. airframe: derived from the flight limits so that one
    # action takes a channel across its authority in authority_time_s: alpha_v = (v_max -
    # v_min) / 2 / T, alpha_w = turn_rate_max / T, alpha_d = climb_rate_max / T (the seed's
    # 1 m/s^2, 0.063 rad/s^2, 0.5 m/s^2 belong to its 42 m/s airframe and change a Ranger's
    # path by centimetres in the second before contact).
    base_accelerations: Literal["seed", "airframe"] = "seed"
    authority_time_s: float = Field(default=1.0, gt=0.0)
    # Stop separating vertically (threat_relative) once this far apart vertically from the threat.
    vertical_separation_m: float = Field(default=15.0, gt=0.0)
    # false (the seed): the PIDs take back the aircraft at the first decision instant with z != 0.
    # true: the Dec-POMDP keeps it while the threat's *horizontal* predicted closest approach is
    # still <= eps_p; the vertical separation the avoidance created does not count, because the
    # PIDs' altitude target (the formation point) would undo it while the pair still converges.
    hold_until_clear: StrictBool = False


class DecPomdpControllerConfig(_Strict):
    type: Literal["decpomdp"]
    policy: Path
    decision_period_s: float = Field(default=1.0, gt=0.0)
    # eq 3.2 v = v0 + g_v v_b. The seed's v0 = 42 m/s and v_b = 10 m/s (§4.1.2) exceed a small
    # UAV's envelope; defaults: v0 = the airframe's cruise speed, v_b = (10/42) v0 (the seed's
    # ratio), both clipped to the flight limits.
    v0_mps: Optional[float] = Field(default=None, gt=0.0)
    v_b_mps: Optional[float] = Field(default=None, ge=0.0)
    # eq 3.3 omega = g_w omega_b. The seed's 0.05 rad/s (§4.1.2) at 42 m/s is an 840 m turning
    # radius against a 15-30 m formation; a Ranger at 17 m/s turns 340 m with it. "airframe" =
    # scaled to the airframe: omega_b_fraction * turn_rate_max (0.5: 0.25 rad/s on the Ranger EX,
    # a 68 m radius at 17 m/s, the size of the formation). The default stays the seed's value.
    omega_b_rps: Union[Annotated[float, Field(ge=0.0)], Literal["airframe"]] = 0.05
    omega_b_fraction: float = Field(default=0.5, gt=0.0, le=1.0)
    # "all": nearest of every agent's main point (Algorithm 1); "own": this agent's point only
    # (the seed's time-varying run).
    formation_points: Literal["all", "own"] = "all"
    # seed: eq 3.3 as written, omega = g_w omega_b (bang-bang toward the point's bearing, even
    # when the point is behind: an agent that overshoots its point turns round in a full
    # circle). smooth (project): omega = omega_r + clip(k (bearing error), +-omega_b), and while
    # the point (action 0) is behind, the bearing error is replaced by the reference heading's
    # (Algorithm 2's e_d <= 0 branch), so an agent ahead of its point drops back instead of
    # looping; k = steering_gain_per_s. The speed law (eq 3.2) is unchanged.
    steering: Literal["seed", "smooth"] = "seed"
    # As the hybrid controller's: z = 0 also on a predicted closest approach <= eps_p within
    # this horizon (0 = the seed's current distance).
    collision_lookahead_s: float = Field(default=0.0, ge=0.0, le=30.0)
    steering_gain_per_s: float = Field(default=1.0, gt=0.0)


class PythonControllerConfig(_Strict):
    """A controller of the user's own (formation.control.plugin): ``factory`` is
    ``FILE.py:NAME`` (relative to the scenario's folder) or ``MODULE:NAME``, called per agent
    as ``NAME(context, **options)``."""
    type: Literal["python"]
    factory: str = Field(min_length=3)
    options: dict[str, Any] = Field(default_factory=dict)

    @field_validator("options", mode="before")
    @classmethod
    def _no_options(cls, value: Any) -> Any:
        # `options:` with every option commented out is YAML's null: no options, as omitted
        return {} if value is None else value


ControllerConfig = Annotated[
    Union[PidControllerConfig, HybridControllerConfig, DecPomdpControllerConfig,
          PythonControllerConfig],
    Field(discriminator="type"),
]


def resolve_policy_path(path: Path, base_dir: Path) -> Path:
    """A scenario's policy path: relative paths resolve against the scenario's folder."""
    return path if path.is_absolute() else Path(base_dir) / path


def make_controller(config: ControllerConfig, *, agent_id: int, agent_ids: Sequence[int],
                    gains_speed: PIDGains, gains_turn: PIDGains, limits: FlightLimits,
                    base_dir: Path, seed: int, outer_dt_s: float,
                    field_prefix: str | None = None) -> "Controller":
    """Build agent ``agent_id``'s controller; ``agent_ids`` is the fleet in scenario order.

    The policy file (relative paths resolve against ``base_dir``) must be for
    ``len(agent_ids)`` agents and the controller's numbers of actions and observations; this
    agent executes the policy of its position in ``agent_ids``. A ConfigError's ``field`` is
    the dotted path *inside the controller section* (``policy``, ``speed.n_f``...), prefixed by
    ``field_prefix`` if given: the scenario loader prepends ``agents.<i>.controller`` itself.
    ``seed`` (the run's) and ``outer_dt_s`` are told to a ``python`` controller's factory.
    """
    # Imported here: the controller modules import the config models above.
    from formation.control.detached import DetachedController
    from formation.control.hybrid import HybridController
    from formation.control.policy_exec import load_agent_policy

    ids = list(agent_ids)
    if agent_id not in ids:
        raise ConfigError(f"agent {agent_id} is not in the fleet {ids}")
    index = ids.index(agent_id)
    prefix = field_prefix + "." if field_prefix else ""

    def policy_for(path: Path, n_actions: int, n_observations: int, builder: str):
        if len(ids) < 2:
            # No policy can fit: the models are about pairs of agents (the builders and
            # `formation solve` refuse one agent), yet the error was "policy is for 3 agents,
            # expected 1", sending the user after a one-agent policy.
            raise ConfigError(f"a {config.type} controller needs a fleet of two or more "
                              "aircraft (its Dec-POMDP is about pairs of agents); a lone "
                              "aircraft flies {type: pid}", field=f"{prefix}policy")
        return load_agent_policy(resolve_policy_path(path, base_dir), index, n_agents=len(ids), n_actions=n_actions,
                                 n_observations=n_observations, field=f"{prefix}policy",
                                 builder=builder)

    if isinstance(config, PythonControllerConfig):
        from formation.control.plugin import ControllerContext, build_user_controller

        context = ControllerContext(agent_id, tuple(ids), limits, gains_speed, gains_turn,
                                    outer_dt_s, seed, Path(base_dir))
        return build_user_controller(config.factory, config.options, context,
                                     field_prefix=prefix)
    if isinstance(config, DecPomdpControllerConfig):
        policy = policy_for(config.policy, DETACHED_N_ACTIONS, DETACHED_N_OBSERVATIONS,
                            "detached")
        return DetachedController(config, policy=policy, limits=limits)

    speed = config.speed.apply(gains_speed) if config.speed else gains_speed
    turn = config.turn.apply(gains_turn) if config.turn else gains_turn
    for name, g in (("speed", speed), ("turn", turn)):
        if g.output_min > g.output_max:
            raise ConfigError(f"output_min {g.output_min} > output_max {g.output_max}",
                              field=f"{prefix}{name}")
        if g.kd != 0.0 and not g.n_f > 0.0:
            raise ConfigError("n_f must be > 0 when kd != 0", field=f"{prefix}{name}.n_f")
    # The slow-reference orbit's radius, v / (turn_rate_fraction * turn_rate_max): a fraction
    # of 1e-308 made it infinite, the orbit's guidance NaN and every aircraft "lost: nan" at
    # the first tick (5e-324, a ZeroDivisionError). An orbit wider than the largest distance a
    # scenario may give (1000 km) is no orbit about a formation point.
    orbit_v = min(limits.airspeed_min_mps + config.orbit.airspeed_margin_mps,
                  limits.airspeed_max_mps)
    orbit_w = config.orbit.turn_rate_fraction * limits.turn_rate_max_rps
    if not (orbit_w > 0.0 and orbit_v / orbit_w <= 1e6):
        raise ConfigError(f"an orbit at {config.orbit.turn_rate_fraction:g} of the turn-rate "
                          f"limit ({limits.turn_rate_max_rps:g} rad/s) at {orbit_v:g} m/s "
                          "would be more than 1000 km wide",
                          field=f"{prefix}orbit.turn_rate_fraction")
    if isinstance(config, HybridControllerConfig):
        policy = policy_for(config.policy, HYBRID_N_ACTIONS, HYBRID_N_OBSERVATIONS, "hybrid")
        return HybridController(config, gains_speed=speed, gains_turn=turn, limits=limits,
                                policy=policy)
    if isinstance(config, PidControllerConfig):
        return HybridController(config, gains_speed=speed, gains_turn=turn, limits=limits,
                                policy=None)
    raise ConfigError(f"unknown controller config {type(config).__name__}",
                      field=field_prefix or None)
