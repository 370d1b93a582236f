"""Configuration of the EV world: battery, rewards, prices, drivers, fleet (paper §II.B-II.E, §IV.A).

One pydantic model per concern, grouped in `EVWorldConfig`. Every field carries its meaning and unit in
its description; pydantic errors name the field, the value and the limit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, model_validator

from common.ev_world.shipped_prices import PACKAGED_FOLDER


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class BatteryConfig(_Frozen):
    """Battery and charger of every EV (paper §II.B, §IV.A: all EVs share battery and charger)."""

    capacity_mwh: float = Field(
        0.03, gt=0.0, le=1.0, description="Usable battery capacity C_i in MWh (0.03 MWh = 30 kWh; 1 MVA base)."
    )
    eta_c: float = Field(0.98, gt=0.0, le=1.0, description="Charging efficiency eta_c of eq. (6).")
    eta_d: float = Field(0.98, gt=0.0, le=1.0, description="Discharging efficiency eta_d of eq. (6).")
    a_min: float = Field(
        -0.2, ge=-1.0, lt=0.0, description="Lowest charging rate (most V2G), in SoC per hour (-a_bar^V2G)."
    )
    a_max: float = Field(
        1.0, gt=0.0, le=1.0, description="Highest charging rate (most G2V), in SoC per hour (a_bar^G2V)."
    )
    min_rate: float = Field(
        0.0, ge=0.0, lt=0.2,
        description="Smallest |a| a charging pile delivers, in SoC per hour; a smaller request is idle (a = 0, "
        "the third case of eq. (16)). 0.05 of 30 kWh is 1.5 kW, about a J1772 pile's 6 A minimum at 240 V; "
        "0 takes the paper literally, where a continuous policy is never exactly idle.",
    )
    slot_hours: float = Field(1.0, gt=0.0, le=1.0, description="Length of one control slot in hours.")
    driving_consumption_per_h: float = Field(
        0.05, ge=0.0, le=1.0, description="SoC consumed per hour of driving (paper §IV.C: 5 %/h)."
    )
    out_of_range_action: Literal["clip", "error"] = Field(
        "clip",
        description="Finite actions outside [a_min, a_max]: 'clip' to the bounds (reported in info as "
        "requested vs applied) or 'error'. NaN/inf always raise.",
    )


class RewardConfig(_Frozen):
    """Weights of the reward eqs. (14) and (17) (paper §IV.A values as defaults)."""

    lambda_p: float = Field(9.0, ge=0.0, description="Weight lambda_p of the power reward in eq. (17).")
    lambda_a: float = Field(1.0, ge=0.0, description="Weight lambda_a of the anxiety reward in eq. (17).")
    lambda_g: float = Field(100.0, ge=0.0, description="Weight lambda_g of the grid reward in eq. (17).")
    kappa_ta: float = Field(36.0, ge=0.0, description="Weight kappa_ta of time anxiety in eq. (14).")
    kappa_ra: float = Field(16.0, ge=0.0, description="Weight kappa_ra of range anxiety in eq. (14).")
    anxiety_judged: Literal["slot-start", "slot-end"] = Field(
        "slot-start",
        description="When eqs. (12)-(13) are judged: 'slot-start', at t on SoC_t as the paper writes them (range "
        "anxiety at t = t_d on the SoC the EV leaves with); 'slot-end', at tau = t + 1 on SoC_{t+1}, so the "
        "reward of slot t reflects the action just taken.",
    )


class PriceConfig(_Frozen):
    """Where prices come from and how each station perturbs them (paper §IV.A)."""

    source: Literal["auto", "isone", "synthetic"] = Field(
        "auto",
        description="'isone' and 'auto': real ISO-NE prices, from dir or $FEDV2G_PRICE_DIR when set, else "
        f"the trimmed EIA file shipped with the project ({PACKAGED_FOLDER.as_posix()}); 'synthetic': the embedded "
        "generator calibrated to ISO-NE Jul 2021-Jun 2022.",
    )
    # the run's price-dir (common.run_spec.RunSpec.price_dir); also read as `data_dir`, its key in the saved
    # worlds of the earlier layout (the committed results among them)
    dir: Path | None = Field(
        None, validation_alias=AliasChoices("dir", "data_dir"),
        description="Folder of ISO-NE price files (EIA hub CSVs or ISO-NE day-ahead CSVs). None: "
        "$FEDV2G_PRICE_DIR, else the packaged file's folder.",
    )
    location: str = Field(
        "4000",
        min_length=1,
        description="ISO-NE location: Location ID (day-ahead format) or hub name prefix (EIA format, "
        "'Internal Hub'); '4000' is .H.INTERNAL_HUB and maps to 'Internal Hub' in EIA files.",
    )
    first_day: str = Field("2021-07-01", description="First calendar day (ISO date) of the weekday pool.")
    last_day: str = Field("2022-06-30", description="Last calendar day (ISO date) of the weekday pool.")
    n_test_days: int = Field(100, ge=1, description="Weekdays held out for testing; the rest train.")
    test_days: Literal["chronological", "random"] = Field(
        "chronological",
        description="Which weekdays are held out: 'chronological', the window's first n_test_days usable weekdays "
        "(the paper: 'the first part includes ... 100 weekdays used for simulation'); 'random', a draw seeded "
        "by split_seed that spreads them over every season.",
    )
    split_seed: int = Field(2021, description="Seed of the random choice of the test weekdays (test_days 'random').")
    history_hours: int = Field(48, ge=1, le=168, description="Past hourly prices in the state (n of §II.E).")
    station_noise_usd_per_mwh: float = Field(
        10.0, ge=0.0, description="Per-station per-slot price noise drawn from U[-x, x] $/MWh."
    )
    station_offset_max_h: int = Field(
        4, ge=0, le=12, description="Per-station time offset drawn from the integers in [-x, x] hours."
    )
    price_scale_usd_per_mwh: float = Field(
        100.0,
        gt=0.0,
        description="Normalisation: xi = (price - centre) / scale, used in the state and in eq. (11). Fixed, so "
        "it is the same for real and synthetic prices and for train and test days.",
    )
    centre: Literal["none", "window-mean", "daily-mean", "rolling-24h"] = Field(
        "rolling-24h",
        description="The centre subtracted before scaling: 'none' (xi > 0, every charge costs and every discharge "
        "pays); 'window-mean', the mean wholesale price of the days first_day..last_day (one constant); "
        "'daily-mean', the mean of the price's own local day (uses the day's later hours); 'rolling-24h', the "
        "mean of the 24 hours up to and including the price's hour (causal). Applied to the hub price before "
        "each station's offset and noise.",
    )
    normalisation: Literal["fixed-scale", "z-score"] = Field(
        "fixed-scale",
        description="How the paper's 'normalized' price is scaled after its centre is subtracted: 'fixed-scale', "
        "divided by price_scale_usd_per_mwh (one constant for every day); 'z-score', divided by the standard "
        "deviation over the same span the centre is the mean of ('window-mean': the window's; 'rolling-24h': the "
        "24 hours up to the price's hour; 'daily-mean': the price's own day; 'none': the window's).",
    )
    synthetic_seed: int = Field(7, description="Seed of the synthetic price year (source 'synthetic').")
    max_fill_gap_hours: int = Field(
        12, ge=0, description="Longest run of missing hours filled by linear interpolation; longer: error."
    )


class DriverKind(_Frozen):
    """One kind of driver: travel habits (after paper Fig. 3 / NHTS 2017) and anxiety parameters."""

    beta1_range: tuple[float, float] = Field(description="SoC^d = beta1 ~ U[lo, hi] per parking session.")
    trip_hours_range: tuple[float, float] = Field(description="Trip duration ~ U[lo, hi] hours (each way).")
    anxiety_hours_range: tuple[float, float] = Field(
        (1.0, 4.0), description="Length d ~ U[lo, hi] h (rounded, at least 1) of the anxiety window t_x = t_d - d "
        "(DriverConfig.anxiety_onset 'window').")
    home_departure_mean_h: float = Field(7.5, ge=0.0, lt=24.0, description="Mean morning departure (h).")
    home_departure_sd_h: float = Field(1.0, ge=0.0, description="Std of the morning departure (h).")
    home_departure_clip_h: tuple[float, float] = Field((5.0, 10.0), description="Bounds of it (h).")
    office_departure_mean_h: float = Field(17.0, ge=0.0, lt=24.0, description="Mean office departure (h).")
    office_departure_sd_h: float = Field(1.0, ge=0.0, description="Std of the office departure (h).")
    office_departure_clip_h: tuple[float, float] = Field((15.0, 20.0), description="Bounds of it (h).")

    @model_validator(mode="after")
    def _ranges(self) -> DriverKind:
        for name in ("beta1_range", "trip_hours_range", "anxiety_hours_range", "home_departure_clip_h",
                     "office_departure_clip_h"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: lower bound {lo} must be <= upper bound {hi}")
        lo, hi = self.beta1_range
        if not (lo >= 0.0 and hi <= 1.0):
            raise ValueError(f"beta1_range: ({lo}, {hi}) must lie in [0, 1]")
        if self.trip_hours_range[0] < 0.5:
            raise ValueError(f"trip_hours_range: lower bound {self.trip_hours_range[0]} must be >= 0.5 h")
        return self


def _default_kinds() -> tuple[DriverKind, ...]:
    return (
        # The paper's "duration of three EVs is randomly distributed in [1,4], [1,2] and [2,4]" serves both
        # readings: the trip's length and the anxiety window's (docs/modeling-choices.md, "Anxiety onset").
        DriverKind(beta1_range=(0.85, 0.95), trip_hours_range=(1.0, 4.0), anxiety_hours_range=(1.0, 4.0)),
        # Kind 2 leaves the office early (paper §IV.A).
        DriverKind(
            beta1_range=(0.85, 0.90),
            trip_hours_range=(1.0, 2.0),
            anxiety_hours_range=(1.0, 2.0),
            office_departure_mean_h=15.0,
            office_departure_clip_h=(12.0, 18.0),
        ),
        # Kind 3 works overtime and comes home late.
        DriverKind(
            beta1_range=(0.90, 0.95),
            trip_hours_range=(2.0, 4.0),
            anxiety_hours_range=(2.0, 4.0),
            office_departure_mean_h=20.0,
            office_departure_clip_h=(18.0, 23.0),
        ),
    )


class DriverConfig(_Frozen):
    """Driver population and the per-session random quantities (paper §IV.A)."""

    kinds: tuple[DriverKind, ...] = Field(default_factory=_default_kinds, min_length=1,
                                          description="Driver kinds (default: the paper's three).")
    kind_ratio: tuple[int, ...] = Field((3, 1, 1), description="Ratio of the kinds in the fleet (3:1:1).")
    beta2_mean: float = Field(9.0, description="Mean of the shape parameter beta2 ~ N(mean, sd).")
    beta2_sd: float = Field(1.0, ge=0.0, description="Std of beta2.")
    beta2_clip: tuple[float, float] = Field((6.0, 12.0), description="Bounds of beta2 (never 0).")
    initial_soc_range: tuple[float, float] = Field((0.0, 0.95), description="Initial SoC ~ U[lo, hi].")
    min_stay_h: int = Field(1, ge=1, description="Shortest parking stay in hours (keeps schedules ordered).")
    anxiety_onset: Literal["window", "stay"] = Field(
        "window",
        description="How t_x in [t_a, t_d) is drawn: 'window', t_x = max(t_a, t_d - d) with d from the kind's "
        "anxiety_hours_range (the driver grows anxious in the last hours before leaving); 'stay', uniform over "
        "the session's integer hours [t_a, t_d - 1].",
    )

    @model_validator(mode="after")
    def _check(self) -> DriverConfig:
        if len(self.kind_ratio) != len(self.kinds):
            raise ValueError(f"kind_ratio: {len(self.kind_ratio)} entries for {len(self.kinds)} kinds")
        if any(r < 0 for r in self.kind_ratio) or sum(self.kind_ratio) == 0:
            raise ValueError(f"kind_ratio: {self.kind_ratio} must be non-negative with a positive sum")
        lo, hi = self.beta2_clip
        if not lo <= hi or lo <= 0.0 <= hi:
            raise ValueError(f"beta2_clip: ({lo}, {hi}) must be ordered and exclude 0")
        lo, hi = self.initial_soc_range
        if not 0.0 <= lo <= hi <= 1.0:
            raise ValueError(f"initial_soc_range: ({lo}, {hi}) must be ordered within [0, 1]")
        return self


class FleetConfig(_Frozen):
    """The fleet on the network."""

    # also read as `n_evs`, its key in the config files of older runs (the committed results among them)
    num_evs: int = Field(30, ge=1, le=10_000, validation_alias=AliasChoices("num_evs", "n_evs"),
                         description="Number of EVs (paper: 30).")
    case: str = Field("case74ds", min_length=1, description="Grid case name for grid.physics.network.load_case.")
    fleet_seed: int = Field(0, description="Seed of the fixed per-EV draws: home and office buses.")
    distinct_home_buses: bool = Field(
        True, description="Give every EV its own home station while stations suffice (paper: 'separately')."
    )


# Each reading of the paper where it is ambiguous, as the fields that carry it (docs/modeling-choices.md,
# "Readings of the paper"). "paper" (the default) takes every sentence literally: one simulation carried from
# day to day in training and test, the initial SoC drawn once; "table-i" is "paper" with every training
# episode and test day started afresh at 00:00, the protocol whose magnitudes match the paper's Table I (the
# fixed yardstick); "alternative" is the other side of each reading, kept selectable.
_PAPER: dict[str, dict[str, object] | object] = {
    "drivers": {"anxiety_onset": "window"},
    "battery": {"min_rate": 0.0},
    "reward": {"anxiety_judged": "slot-start"},
    "prices": {"centre": "rolling-24h", "test_days": "chronological"},
    "train_protocol": "continuous",
    "test_protocol": "continuous",
}
WORLD_PRESETS: dict[str, dict[str, dict[str, object] | object]] = {
    "table-i": {**_PAPER, "train_protocol": "independent-days", "test_protocol": "independent-days"},
    "paper": _PAPER,
    "alternative": {
        "drivers": {"anxiety_onset": "stay"},
        "battery": {"min_rate": 0.05},
        "reward": {"anxiety_judged": "slot-end"},
        "prices": {"centre": "none", "test_days": "random"},
        "train_protocol": "independent-days",
        "test_protocol": "independent-days",
    },
}


class EVWorldConfig(_Frozen):
    """Everything the EV environments need; one object shared by gymnasium and PettingZoo faces.

    `preset` fills every reading of the paper (WORLD_PRESETS) before the fields given beside it, so
    {"preset": "alternative", "battery": {"min_rate": 0}} is the alternative world without the idle band.
    """

    preset: Literal["table-i", "paper", "alternative"] = Field(
        "paper", description="The readings of the paper this world starts from (WORLD_PRESETS); fields given "
        "beside it override single readings.")
    battery: BatteryConfig = Field(default_factory=BatteryConfig, description="Battery and charger.")
    reward: RewardConfig = Field(default_factory=RewardConfig, description="Reward weights.")
    prices: PriceConfig = Field(default_factory=PriceConfig, description="Prices and station noise.")
    drivers: DriverConfig = Field(default_factory=DriverConfig, description="Driver habits.")
    fleet: FleetConfig = Field(default_factory=FleetConfig, description="Fleet size, case and seed.")
    observe_grid: bool = Field(
        False,
        description="Beyond the paper's state: two more observations, the last broadcast power change g_{t-1} "
        "(eq. (15), in units of the whole fleet charging at its maximum power) and the EV's own g_i,{t-1} (in units "
        "of one EV at its maximum power); both 0 in an episode's first slot. The paper's EVs receive g_t every slot "
        "but its state leaves it out. Needs the grid's answer before the next action: no episode batching.",
    )
    train_protocol: Literal["continuous", "independent-days"] = Field(
        "continuous",
        description="How training episodes follow one another: 'continuous', each episode starts from the SoC and "
        "the overnight home session the fleet's previous episode ended with (one simulation carried from day to "
        "day; the initial SoC is drawn once, at the first episode); 'independent-days', every episode starts "
        "afresh at 00:00 with every EV at home and a fresh SoC draw.",
    )
    test_protocol: Literal["continuous", "independent-days"] = Field(
        "continuous",
        description="How the held-out weekdays are run: 'continuous', one uninterrupted simulation (the paper's "
        "'100-weekday charging control simulation'), each day starting with the SoC and the overnight home "
        "session the day before ended with; 'independent-days', one fresh one-day episode per test day.",
    )

    @model_validator(mode="before")
    @classmethod
    def _apply_preset(cls, data: object) -> object:
        if not isinstance(data, dict):
            return data
        name = data.get("preset", "paper")
        if name not in WORLD_PRESETS:
            raise ValueError(f"unknown world preset {name!r}; choose one of {', '.join(WORLD_PRESETS)}")
        merged: dict[str, object] = {}
        for key, value in WORLD_PRESETS[name].items():
            given = data.get(key)
            if isinstance(value, dict):
                given_dict = given.model_dump() if isinstance(given, BaseModel) else dict(given or {})
                merged[key] = {**value, **given_dict}
            else:
                merged[key] = given if key in data else value
        return {**data, **merged, "preset": name}

    def with_prices(self, **fields: object) -> EVWorldConfig:
        """A copy with some price settings replaced, validated as PriceConfig validates them."""
        prices = PriceConfig.model_validate({**self.prices.model_dump(), **fields})
        return self.model_copy(update={"prices": prices})

    def with_run_prices(self, source: str | None, folder: str | Path | None) -> EVWorldConfig:
        """A copy with a run's price-source and price-dir (None or "": the world's own)."""
        return self.with_prices(**({"source": source} if source else {}), **({"dir": folder} if folder else {}))


def world_config(preset: str = "paper", **overrides: object) -> EVWorldConfig:
    """The world of a preset with some sections overridden, e.g. world_config("paper", battery={"min_rate": 0.05})."""
    return EVWorldConfig.model_validate({"preset": preset, **overrides})


def world_fields(text: str) -> dict[str, Any]:
    """The world as a user writes it (`--world`, the run config's `world`): a preset's name ("paper"), or JSON of
    world fields over their preset's ('{"preset": "paper", "battery": {"min_rate": 0.05}}')."""
    return json.loads(text) if text.lstrip().startswith("{") else {"preset": text}
