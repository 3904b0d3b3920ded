"""The offline experts' tunable constraints, and the Delta Constraint lessons that set them.

``RuleParams`` holds the numbers the rule teacher's traffic rules read: separations, gap
acceptance, headways, the minimum TTCP to enter a conflict zone; and the two the predictive
teacher reads (``predict_margin_m``, its margin around the ego vehicle, and
``predict_others_p``, how sure its advice's probabilities are). Each is typed, bounded
and has a default (the values the teachers were written with). A ``ParamLesson`` is one Delta
Constraint in machine-readable form: which parameter, its new value, the value it replaces, why
and where it came from (scenario, reflection round, episode). It travels as the text of a
``constraint`` lesson in the Memory Repository, so a human, an LLM prompt and the rule teacher
all read the same record:

    Entered ahead of a crossing car ... [param buffer_s = 0.5 (was 0.3); round 2; episode 17]

``parse_param_lesson`` reads that suffix back and validates it; a lesson that names an unknown
parameter, or a value out of its bounds, is refused with a message (``InvalidLesson``).
"""

from __future__ import annotations

import re

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from telldrive.names import ScenarioName


class InvalidLesson(ValueError):
    """A lesson or parameter change that does not validate; the message names the field."""


class RuleParams(BaseModel):
    """What the rule teacher's rules read; the defaults are the rules as first written."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    buffer_s: float = Field(
        default=0.3,
        ge=0.0,
        le=2.0,
        description="required separation in time of two vehicles' conflict-zone occupancy [s]",
    )
    zone_m: float = Field(
        default=4.0,
        ge=1.0,
        le=12.0,
        description="length of a conflict zone along a path, beyond the first contact [m]",
    )
    start_acc: float = Field(
        default=2.0,
        ge=0.25,
        le=5.0,
        description="assumed start-up acceleration of a stopped crossing vehicle [m/s2]; "
        "lower: a stopped (yielding) vehicle is assumed to wait longer",
    )
    yield_speed: float = Field(
        default=0.0,
        ge=0.0,
        le=5.0,
        description="a crossing vehicle this slow [m/s] within 10 m of the conflict point is "
        "taken to yield to the ego vehicle (its occupancy is not checked); 0: none is",
    )
    min_enter_ttcp_s: float = Field(
        default=0.0,
        ge=0.0,
        le=6.0,
        description="minimum TTCP of a crossing vehicle for the ego vehicle to enter its "
        "conflict zone first [s]; 0: off (the occupancy test alone decides)",
    )
    commit_margin_m: float = Field(
        default=0.5,
        ge=0.0,
        le=10.0,
        description="the ego vehicle is committed to the junction when braking would stop it "
        "more than this beyond the stop line [m]",
    )
    min_gap_m: float = Field(
        default=2.5, ge=0.5, le=10.0, description="bumper gap kept to a leader at standstill [m]"
    )
    headway_s: float = Field(
        default=0.5,
        ge=0.0,
        le=3.0,
        description="extra gap to a leader per m/s of closing speed [s]",
    )
    gap_accept: float = Field(
        default=1.0,
        ge=0.5,
        le=3.0,
        description="scale of the gaps a lane change needs ahead and behind in the target lane",
    )
    predict_margin_m: float = Field(
        default=1.0,
        ge=0.0,
        le=3.0,
        description="the predictive teacher's margin: its model takes the ego vehicle this much "
        "longer and wider [m] (telldrive.teachers.predictive; the rule teacher does not read it)",
    )
    predict_speed_spread: float = Field(
        default=0.0,
        ge=0.0,
        le=3.0,
        description="the predictive teacher's doubt about the other drivers' desired speeds "
        "[m/s]: with it above 0 a plan must also get through the model with every other "
        "driver's desired speed this much higher and this much lower (three models instead of "
        "one; telldrive.teachers.predictive; the rule teacher does not read it)",
    )
    predict_others_p: float = Field(
        default=0.05,
        ge=0.0,
        le=0.2,
        description="the probability the predictive teacher leaves to each offered action other "
        "than its choice (its advice's probabilities: the target of la-ppo's KL term); at most "
        "0.2, so that with all five actions offered its choice is never less likely than "
        "another; the rule teacher does not read it",
    )

    def changed(self, **values: float) -> RuleParams:
        """A copy with ``values`` set, validated (``InvalidLesson`` names a bad field)."""
        try:
            return RuleParams.model_validate({**self.model_dump(), **values})
        except ValidationError as exc:
            raise InvalidLesson(_first_error(exc)) from exc


DEFAULT_PARAMS = RuleParams()
PARAM_NAMES: tuple[str, ...] = tuple(RuleParams.model_fields)
#: The parameters that only the predictive teacher reads.
PREDICTIVE_PARAMS: tuple[str, ...] = (
    "predict_margin_m",
    "predict_others_p",
    "predict_speed_spread",
)


def _first_error(exc: ValidationError) -> str:
    err = exc.errors()[0]
    msg = str(err["msg"]).removeprefix("Value error, ")
    where = ".".join(str(p) for p in err["loc"])
    return f"{where}: {msg}" if where else msg


class ParamLesson(BaseModel):
    """One Delta Constraint: set ``param`` to ``value`` in ``scenario``, and why."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: ScenarioName
    param: str
    value: float
    previous: float
    reason: str = Field(min_length=1, max_length=1500)
    round: int | None = Field(default=None, ge=0, description="reflection round")
    episode: int | None = Field(default=None, ge=0, description="the episode reflected on")

    @model_validator(mode="after")
    def _known_and_bounded(self) -> ParamLesson:
        if self.param not in PARAM_NAMES:
            raise ValueError(
                f"unknown rule parameter {self.param!r}; expected one of {', '.join(PARAM_NAMES)}"
            )
        DEFAULT_PARAMS.changed(**{self.param: self.value})  # bounds, InvalidLesson names them
        return self

    def apply(self, params: RuleParams) -> RuleParams:
        return params.changed(**{self.param: self.value})

    def text(self) -> str:
        where = "".join(
            f"; {name} {v}"
            for name, v in (("round", self.round), ("episode", self.episode))
            if v is not None
        )
        return (
            f"{self.reason.strip()} [param {self.param} = {self.value:g} "
            f"(was {self.previous:g}){where}]"
        )


_SUFFIX = re.compile(
    r"\[param (?P<param>[a-z_]+) = (?P<value>[-+0-9.eE]+) \(was (?P<previous>[-+0-9.eE]+)\)"
    r"(?:; round (?P<round>\d+))?(?:; episode (?P<episode>\d+))?\]\s*$"
)


def parse_param_lesson(scenario: ScenarioName, text: str) -> ParamLesson | None:
    """The parameter change a constraint lesson's text carries; None for a text-only lesson.

    Raises ``InvalidLesson`` for a suffix that names an unknown parameter or a value out of
    bounds.
    """
    m = _SUFFIX.search(text)
    if m is None:
        return None
    try:
        return ParamLesson(
            scenario=scenario,
            param=m["param"],
            value=float(m["value"]),
            previous=float(m["previous"]),
            reason=text[: m.start()].strip() or "(no reason given)",
            round=int(m["round"]) if m["round"] else None,
            episode=int(m["episode"]) if m["episode"] else None,
        )
    except ValidationError as exc:
        raise InvalidLesson(_first_error(exc)) from exc
    except ValueError as exc:
        raise InvalidLesson(str(exc)) from exc
