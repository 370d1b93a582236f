from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class JoinRequest(_message.Message):
    __slots__ = ("ev_id", "bus_ids", "token")
    EV_ID_FIELD_NUMBER: _ClassVar[int]
    BUS_IDS_FIELD_NUMBER: _ClassVar[int]
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    ev_id: str
    bus_ids: _containers.RepeatedScalarFieldContainer[int]
    token: str
    def __init__(self, ev_id: _Optional[str] = ..., bus_ids: _Optional[_Iterable[int]] = ..., token: _Optional[str] = ...) -> None: ...

class JoinReply(_message.Message):
    __slots__ = ("case_name", "station_bus_ids", "num_evs", "slots_per_episode", "slot_deadline_s", "seed", "bus_ids", "first_slot_deadline_s")
    CASE_NAME_FIELD_NUMBER: _ClassVar[int]
    STATION_BUS_IDS_FIELD_NUMBER: _ClassVar[int]
    NUM_EVS_FIELD_NUMBER: _ClassVar[int]
    SLOTS_PER_EPISODE_FIELD_NUMBER: _ClassVar[int]
    SLOT_DEADLINE_S_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    BUS_IDS_FIELD_NUMBER: _ClassVar[int]
    FIRST_SLOT_DEADLINE_S_FIELD_NUMBER: _ClassVar[int]
    case_name: str
    station_bus_ids: _containers.RepeatedScalarFieldContainer[int]
    num_evs: int
    slots_per_episode: int
    slot_deadline_s: float
    seed: int
    bus_ids: _containers.RepeatedScalarFieldContainer[int]
    first_slot_deadline_s: float
    def __init__(self, case_name: _Optional[str] = ..., station_bus_ids: _Optional[_Iterable[int]] = ..., num_evs: _Optional[int] = ..., slots_per_episode: _Optional[int] = ..., slot_deadline_s: _Optional[float] = ..., seed: _Optional[int] = ..., bus_ids: _Optional[_Iterable[int]] = ..., first_slot_deadline_s: _Optional[float] = ...) -> None: ...

class SlotAction(_message.Message):
    __slots__ = ("slot", "bus_id", "power_mw")
    SLOT_FIELD_NUMBER: _ClassVar[int]
    BUS_ID_FIELD_NUMBER: _ClassVar[int]
    POWER_MW_FIELD_NUMBER: _ClassVar[int]
    slot: int
    bus_id: int
    power_mw: float
    def __init__(self, slot: _Optional[int] = ..., bus_id: _Optional[int] = ..., power_mw: _Optional[float] = ...) -> None: ...

class Submission(_message.Message):
    __slots__ = ("ev_id", "token", "episode", "actions", "leaving")
    EV_ID_FIELD_NUMBER: _ClassVar[int]
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    LEAVING_FIELD_NUMBER: _ClassVar[int]
    ev_id: str
    token: str
    episode: int
    actions: _containers.RepeatedCompositeFieldContainer[SlotAction]
    leaving: bool
    def __init__(self, ev_id: _Optional[str] = ..., token: _Optional[str] = ..., episode: _Optional[int] = ..., actions: _Optional[_Iterable[_Union[SlotAction, _Mapping]]] = ..., leaving: _Optional[bool] = ...) -> None: ...

class SubmitReply(_message.Message):
    __slots__ = ("episode", "accepted")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    episode: int
    accepted: int
    def __init__(self, episode: _Optional[int] = ..., accepted: _Optional[int] = ...) -> None: ...

class SubscribeRequest(_message.Message):
    __slots__ = ("ev_id", "token")
    EV_ID_FIELD_NUMBER: _ClassVar[int]
    TOKEN_FIELD_NUMBER: _ClassVar[int]
    ev_id: str
    token: str
    def __init__(self, ev_id: _Optional[str] = ..., token: _Optional[str] = ...) -> None: ...

class Broadcast(_message.Message):
    __slots__ = ("episode", "slot", "g_mw", "g_i_mw", "price", "counted", "idle", "v_min_pu", "v_max_pu", "feasible", "price_date")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    SLOT_FIELD_NUMBER: _ClassVar[int]
    G_MW_FIELD_NUMBER: _ClassVar[int]
    G_I_MW_FIELD_NUMBER: _ClassVar[int]
    PRICE_FIELD_NUMBER: _ClassVar[int]
    COUNTED_FIELD_NUMBER: _ClassVar[int]
    IDLE_FIELD_NUMBER: _ClassVar[int]
    V_MIN_PU_FIELD_NUMBER: _ClassVar[int]
    V_MAX_PU_FIELD_NUMBER: _ClassVar[int]
    FEASIBLE_FIELD_NUMBER: _ClassVar[int]
    PRICE_DATE_FIELD_NUMBER: _ClassVar[int]
    episode: int
    slot: int
    g_mw: float
    g_i_mw: float
    price: float
    counted: _containers.RepeatedScalarFieldContainer[str]
    idle: _containers.RepeatedScalarFieldContainer[str]
    v_min_pu: float
    v_max_pu: float
    feasible: bool
    price_date: str
    def __init__(self, episode: _Optional[int] = ..., slot: _Optional[int] = ..., g_mw: _Optional[float] = ..., g_i_mw: _Optional[float] = ..., price: _Optional[float] = ..., counted: _Optional[_Iterable[str]] = ..., idle: _Optional[_Iterable[str]] = ..., v_min_pu: _Optional[float] = ..., v_max_pu: _Optional[float] = ..., feasible: _Optional[bool] = ..., price_date: _Optional[str] = ...) -> None: ...

class EpisodeRequest(_message.Message):
    __slots__ = ("episode",)
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    episode: int
    def __init__(self, episode: _Optional[int] = ...) -> None: ...

class EpisodeInfo(_message.Message):
    __slots__ = ("episode", "first_date", "n_days", "price")
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    FIRST_DATE_FIELD_NUMBER: _ClassVar[int]
    N_DAYS_FIELD_NUMBER: _ClassVar[int]
    PRICE_FIELD_NUMBER: _ClassVar[int]
    episode: int
    first_date: str
    n_days: int
    price: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, episode: _Optional[int] = ..., first_date: _Optional[str] = ..., n_days: _Optional[int] = ..., price: _Optional[_Iterable[float]] = ...) -> None: ...

class HealthRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class HealthReply(_message.Message):
    __slots__ = ("status", "episode", "slot", "joined", "solve_ms_p50", "connected", "streams", "refused", "tarpitted")
    STATUS_FIELD_NUMBER: _ClassVar[int]
    EPISODE_FIELD_NUMBER: _ClassVar[int]
    SLOT_FIELD_NUMBER: _ClassVar[int]
    JOINED_FIELD_NUMBER: _ClassVar[int]
    SOLVE_MS_P50_FIELD_NUMBER: _ClassVar[int]
    CONNECTED_FIELD_NUMBER: _ClassVar[int]
    STREAMS_FIELD_NUMBER: _ClassVar[int]
    REFUSED_FIELD_NUMBER: _ClassVar[int]
    TARPITTED_FIELD_NUMBER: _ClassVar[int]
    status: str
    episode: int
    slot: int
    joined: int
    solve_ms_p50: float
    connected: int
    streams: int
    refused: int
    tarpitted: int
    def __init__(self, status: _Optional[str] = ..., episode: _Optional[int] = ..., slot: _Optional[int] = ..., joined: _Optional[int] = ..., solve_ms_p50: _Optional[float] = ..., connected: _Optional[int] = ..., streams: _Optional[int] = ..., refused: _Optional[int] = ..., tarpitted: _Optional[int] = ...) -> None: ...
