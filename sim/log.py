"""The flight log: a Replay written as MCAP that Foxglove opens (DESIGN.md, "Flight log (MCAP)").

Lifecycle: start (profile ""), register the schemas and channels of sim.schemas.CHANNELS, attach
the mission file and the plan byte for byte, the ground users once at the first step, one
message per step on every per-step topic, the metadata records `uavsim.run` and
`uavsim.results`, finish (summary and indexes). Chunks are zstd-compressed (lz4, then none, when
the compressor is not installed).

Writers (`write_log(..., writer=...)`): "foxglove", the default, foxglove-sdk's Rust MCAP writer
(about 1.5 us a message), and "mcap", the plain `mcap` package's pure-Python Writer (about 9 us a
message). Both write the same schemas, channels, messages (byte for byte), attachments,
metadata, chunks and indexes. They differ in the header's library, which foxglove-sdk fixes to its
own ("foxglove-sdk-python/<v> mcap-rust/<v>"; its Python API cannot set it) where "mcap" writes
"uav-ee-planner sim <version>" as DESIGN.md asks; the product and its version are in the
`uavsim.run` metadata (`sim_version`) either way, so the default takes the writer that makes a
50 Hz replay of the paper mission three times faster. foxglove-sdk also numbers messages per
channel from 1 instead of by step, and leaves out a channel that gets no message (a replay
interrupted before its first step).

Message text: JSON templates filled column by column; a float's text is the shortest that reads
back as the same float, orjson's when it is installed (~10x faster than float.__repr__; it
differs from json.dumps's only in exponents, 1e-7 for 1e-07), else float.__repr__'s.

Time: log_time = publish_time = origin + k dt_ns, integer nanoseconds from a real UNIX-epoch
origin; every message's `timestamp {sec, nsec}` is that same instant.

The file is written under a temporary name in the destination folder and renamed when finished,
so a reader never sees a file that is being written. If the replay is interrupted
(KeyboardInterrupt, which the `sim` command also raises on SIGTERM), the steps written so far are
finished into an indexed file whose metadata says ``status: interrupted`` (with `n_steps` and
the results over those steps), renamed into place, and ReplayInterrupted is raised; on any other
error the temporary file is removed. A killed process leaves only the temporary file, never a
file under the requested name.
"""

from __future__ import annotations

import itertools
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from mcap.writer import CompressionType, Writer

from mavlink_bridge.geodesy import local_to_geodetic
from planner.errors import OutputError
from sim import __version__
from sim import schemas as S
from sim.replay import Replay, summarise
from sim.vehicle import PHASES

try:  # the text of many floats at once, ~10x faster than float.__repr__ (optional)
    import orjson as _orjson
except ImportError:  # pragma: no cover - depends on the environment
    _orjson = None

LIBRARY = f"uav-ee-planner sim {__version__}"
_ENCODER = json.JSONEncoder(allow_nan=False, separators=(",", ":"))
#: Steps between two calls of the progress callback.
PROGRESS_EVERY = 500
#: The writers write_log can use; DEFAULT_WRITER when none is named.
WRITERS = ("mcap", "foxglove")
DEFAULT_WRITER = "foxglove"


class ReplayInterrupted(KeyboardInterrupt):
    """The replay was interrupted; the log holds the first `steps` steps and says so."""

    def __init__(self, path: Path, steps: int, total: int):
        super().__init__(f"{path}: interrupted after {steps} of {total} steps; the log holds those "
                         "and its metadata says status interrupted")
        self.path, self.steps, self.total = path, steps, total


@dataclass(frozen=True)
class Attachment:
    """A file attached to the log as it was read: name, media type, bytes."""

    name: str
    media_type: str
    data: bytes


def _compression() -> str:
    try:
        import zstandard  # noqa: F401
        return "zstd"
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401
        return "lz4"
    except ImportError:
        return ""


#: log(data, log_time_ns): write one message on one channel.
Log = Callable[[bytes, int], None]


class _McapWriter:
    """The plain `mcap` package's Writer."""

    def __init__(self, path: str, compression: str, chunk_size: int | None = None):
        self._stream = open(path, "wb")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}
        self._w = Writer(self._stream, compression=kinds[compression],
                         **({"chunk_size": chunk_size} if chunk_size else {}))
        self._w.start(profile=S.PROFILE, library=LIBRARY)

    def channel(self, topic: str, schema: dict) -> Log:
        sid = self._w.register_schema(name=schema["title"], encoding=S.SCHEMA_ENCODING,
                                      data=json.dumps(schema, allow_nan=False).encode())
        cid = self._w.register_channel(topic=topic, message_encoding=S.MESSAGE_ENCODING, schema_id=sid)
        add, sequence = self._w.add_message, itertools.count().__next__  # per-step channels: the step
        return lambda data, t: add(cid, t, data, t, sequence())

    def attach(self, att: Attachment, t: int) -> None:
        self._w.add_attachment(create_time=t, log_time=t, name=att.name, media_type=att.media_type, data=att.data)

    def metadata(self, name: str, record: dict[str, str]) -> None:
        self._w.add_metadata(name, record)

    def finish(self) -> None:
        self._w.finish()
        self._stream.close()

    def abort(self) -> None:
        self._stream.close()


class _FoxgloveWriter:
    """foxglove-sdk's MCAP writer (Rust): a Context of its own, one Channel per topic."""

    def __init__(self, path: str, compression: str, chunk_size: int | None = None):
        try:
            import foxglove
            from foxglove.mcap import MCAPCompression, MCAPWriteOptions
        except ImportError:
            raise OutputError("writer 'foxglove': the foxglove-sdk package is not installed") from None
        self._fg = foxglove
        kinds = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "": None}
        # compression_threads=0: compress on this thread (the default starts one per CPU).
        opts = MCAPWriteOptions(compression=kinds[compression], profile=S.PROFILE, compression_threads=0,
                                **({"chunk_size": chunk_size} if chunk_size else {}))
        self._ctx = foxglove.Context()
        self._channels = []
        self._w = foxglove.open_mcap(path, allow_overwrite=True, context=self._ctx, writer_options=opts)

    def channel(self, topic: str, schema: dict) -> Log:
        ch = self._fg.Channel(topic, message_encoding=S.MESSAGE_ENCODING, context=self._ctx,
                              schema=self._fg.Schema(name=schema["title"], encoding=S.SCHEMA_ENCODING,
                                                     data=json.dumps(schema, allow_nan=False).encode()))
        self._channels.append(ch)
        base = getattr(ch, "base", None)  # Channel.log(bytes) hands the bytes to base.log, one frame less
        if base is not None and hasattr(base, "log"):
            return base.log
        log = ch.log
        return lambda data, t: log(data, log_time=t)

    def attach(self, att: Attachment, t: int) -> None:
        self._w.attach(log_time=t, create_time=t, name=att.name, media_type=att.media_type, data=att.data)

    def metadata(self, name: str, record: dict[str, str]) -> None:
        self._w.write_metadata(name, record)

    def finish(self) -> None:
        self._w.close()
        for ch in self._channels:
            ch.close()

    abort = finish  # the file is removed after


def _open_writer(name: str, path: str, compression: str, chunk_size: int | None):
    if name == "mcap":
        return _McapWriter(path, compression, chunk_size)
    if name == "foxglove":
        return _FoxgloveWriter(path, compression, chunk_size)
    raise OutputError(f"writer: expected one of {', '.join(WRITERS)}, got {name!r}")


def _floats(a) -> list[bytes]:
    """The JSON text (UTF-8) of every number of `a` (flattened, all finite): the shortest text that
    reads back as the same float (orjson's; else float.__repr__'s, what json.dumps writes)."""
    v = np.ascontiguousarray(a, dtype=float).ravel()
    if _orjson is None or len(v) == 0:
        return [repr(x).encode() for x in v.tolist()]
    return _orjson.dumps(v, option=_orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")


def _strings(d: dict) -> dict[str, str]:
    """Metadata values as strings: numbers by repr, lists and dicts as JSON, None left out."""
    out = {}
    for k, v in d.items():
        if v is None:
            continue
        out[k] = v if isinstance(v, str) else _ENCODER.encode(v) if isinstance(v, (list, dict, bool)) else repr(v)
    return out


def _yaw_quaternions(velocity: np.ndarray) -> tuple[list[float], list[float]]:
    """z and w of the heading quaternion (yaw along the horizontal velocity, held while slow)."""
    speed = np.linalg.norm(velocity[:, :2], axis=1)
    yaw = np.arctan2(velocity[:, 1], velocity[:, 0])
    moving = speed > 0.1
    last = np.maximum.accumulate(np.where(moving, np.arange(len(yaw)), 0))
    yaw = np.where(moving[last], yaw[last], 0.0)
    return np.sin(0.5 * yaw).tolist(), np.cos(0.5 * yaw).tolist()


def _ground_users(r: Replay, stamp: dict) -> tuple[dict, dict]:
    users = r.scenario.users
    lat, lon = local_to_geodetic(users[:, 0], users[:, 1], r.mission.home)
    white = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
    entities = []
    for k, (x, y) in enumerate(users.tolist()):
        pose = {"position": {"x": x, "y": y, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
        label = {"position": {"x": x, "y": y, "z": 15.0}, "orientation": pose["orientation"]}
        entities.append({
            "timestamp": stamp, "frame_id": S.FRAME_MAP, "id": f"user-{k}", "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": "user", "value": str(k)}],
            "arrows": [], "cubes": [], "cylinders": [], "lines": [], "triangles": [], "models": [],
            "spheres": [{"pose": pose, "size": {"x": 10.0, "y": 10.0, "z": 10.0},
                         "color": {"r": 0.1, "g": 0.5, "b": 1.0, "a": 0.9}}],
            "texts": [{"pose": label, "billboard": True, "font_size": 14.0, "scale_invariant": True,
                       "color": white, "text": f"user {k}"}]})
    features = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(b), float(a)]},
                 "properties": {"name": f"user {k}"}} for k, (a, b) in enumerate(zip(lat.tolist(), lon.tolist()))]
    geo = {"geojson": _ENCODER.encode({"type": "FeatureCollection", "features": features})}
    return {"deletions": [], "entities": entities}, geo


def run_metadata(r: Replay, origin_ns: int, n_steps: int, mission: Attachment | None,
                 plan: Attachment | None, status: str, scenario: Attachment | None = None) -> dict[str, str]:
    """The `uavsim.run` record: what was run, with which settings (all values strings).

    `plan` says ``none`` when the flight had no plan (its schedule is then the best one for the
    flown path); `scenario_attachment` names the attached scenario file, when one was attached
    (always without a plan: it says which users, airframe and link the log was evaluated with).
    """
    cfg = r.flight.config
    return _strings({
        "sim_version": __version__, "time_origin_unix_ns": str(origin_ns), "dt_s": cfg.dt_s,
        "dt_ns": str(cfg.dt_ns), "n_steps": str(n_steps), "status": status,
        "mission_attachment": mission.name if mission else "", "planner_attachment": plan.name if plan else "",
        "scenario_attachment": scenario.name if scenario else "",
        "plan": "given" if r.plan is not None else "none",
        "home": [r.mission.home.lat_deg, r.mission.home.lon_deg, r.mission.home.alt_m],
        "users_m": [list(u) for u in r.scenario.users_m],
        "accel_mps2": cfg.accel_mps2, "accel_source": r.accel_source,
        "vehicle_config": cfg.describe(),
        "power_model": "planner.power.propulsion_power gpecm (horizontal v, a) + climb W*max(v_z, 0)",
        "schedule": "plan, mapped by mission progress" if r.plan is not None else "best for the flown path (LP)",
        "end_action": r.flight.end_action,
    })


def write_log(r: Replay, path: str | Path, time_origin_ns: int, mission: Attachment | None = None,
              plan: Attachment | None = None, progress: Callable[[int, int], None] | None = None,
              writer: str | None = None, compression: str | None = None, chunk_size: int | None = None,
              status: str = "complete", scenario: Attachment | None = None) -> dict:
    """Write the replay `r` to the MCAP file `path`; return the results written (uavsim.results).

    time_origin_ns: the UNIX time (ns) of step 0. mission, plan, scenario: the files to attach as read.
    progress(k, n) is called every PROGRESS_EVERY steps. writer: one of WRITERS (default
    DEFAULT_WRITER); compression: "zstd", "lz4" or "" (default: zstd, else lz4, else none);
    chunk_size: the writer's target chunk size in bytes (default: the writer's, 1 MiB). See the
    module docstring for what an interruption leaves; raises OutputError when the folder cannot
    be written. status: what the metadata says of a replay written to its end ("stopped" for a
    stream that ended before the mission did); an interrupted write always says "interrupted".
    """
    path = Path(path)
    if not isinstance(time_origin_ns, int) or time_origin_ns <= 0:
        raise OutputError(f"time origin: expected a positive integer of UNIX nanoseconds, got {time_origin_ns!r}")
    writer = DEFAULT_WRITER if writer is None else writer
    if writer not in WRITERS:
        raise OutputError(f"writer: expected one of {', '.join(WRITERS)}, got {writer!r}")
    compression = _compression() if compression is None else compression
    if compression not in ("zstd", "lz4", ""):
        raise OutputError(f"compression: expected zstd, lz4 or '' (none), got {compression!r}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent if str(path.parent) else ".")
        os.close(fd)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror})") from None
    done = 0
    interrupted = False
    w = None
    try:
        w = _open_writer(writer, tmp, compression, chunk_size)
        channels = {topic: w.channel(topic, schema) for topic, schema in S.CHANNELS.items()}
        for att in (mission, plan, scenario):
            if att is not None:
                w.attach(att, time_origin_ns)
        try:
            done = _write_messages(channels, r, time_origin_ns, progress)
        except KeyboardInterrupt as exc:
            interrupted = True
            done = getattr(exc, "steps_done", 0)
        status = "interrupted" if interrupted else status
        results = dict(r.results) if done == r.n_steps and r.results else summarise(r, done)
        results["status"] = status
        w.metadata(S.METADATA_RUN, run_metadata(r, time_origin_ns, done, mission, plan, status, scenario))
        w.metadata(S.METADATA_RESULTS, _strings(results))
        w.finish()
        w = None
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        if w is not None:
            try:
                w.abort()
            except Exception:  # the file is removed anyway
                pass
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise
    if interrupted:
        raise ReplayInterrupted(path, done, r.n_steps)
    return results


def _write_messages(channels: dict[str, Log], r: Replay, origin_ns: int,
                    progress: Callable[[int, int], None] | None) -> int:
    """One message per step on each per-step topic; returns the number of complete steps."""
    f = r.flight
    n = f.n_steps
    dt_ns = f.config.dt_ns
    home = r.mission.home
    pos, vel, acc = f.position_m, f.velocity_mps, f.acceleration_mps2
    for name, arr in (("position", pos), ("velocity", vel), ("acceleration", acc), ("power", r.total_w),
                      ("snr", r.snr_db), ("rate", r.rate_bps)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"replay: non-finite {name} (a bug: the log never carries NaN)")
    lat, lon = local_to_geodetic(pos[:, 0], pos[:, 1], home)
    text = _floats
    la, lo, x, y, z, alt = text(lat), text(lon), text(pos[:, 0]), text(pos[:, 1]), text(pos[:, 2]), \
        text(home.alt_m + pos[:, 2])
    vx, vy, vz, ax, ay, az = (text(c) for c in (*vel.T, *acc.T))
    qz, qw = (text(q) for q in _yaw_quaternions(vel))
    seq = f.item_seq.tolist()
    phase = [PHASES[i].encode() for i in f.phase.tolist()]
    cmd = text(f.commanded_speed_mps)
    p = r.power
    blade, induced, parasite, climb, total, kappa = (text(c) for c in (p.blade_w, p.induced_w, p.parasite_w,
                                                                      r.climb_w, r.total_w, p.kappa))
    n_users = r.snr_db.shape[1]
    user_cols = []
    for i in range(n_users):
        user_cols += [text(r.snr_db[:, i]), text(r.rate_bps[:, i])]
    sched, best = r.scheduled.tolist(), r.best.tolist()
    steps = range(n)
    times = [origin_ns + k * dt_ns for k in steps]
    sec, nsec = [t // 1_000_000_000 for t in times], [t % 1_000_000_000 for t in times]
    # Messages are JSON written through templates: the same JSON as json.dumps(..., separators=(",", ":"),
    # allow_nan=False) (every number was checked finite above; a float's text is the shortest that reads
    # back as the same float), at a fraction of the cost. The templates are filled column-wise by
    # map/zip, lazily, step by step as the loop below writes them.
    stamp_t = b'{"timestamp":{"sec":%d,"nsec":%d},"step":%d,'
    fix_t = stamp_t + ('"frame_id":"%s","latitude":%%s,"longitude":%%s,"altitude":%%s,'
                       '"position_covariance":[0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0,0.0],"position_covariance_type":0}'
                       % S.FRAME_UAV).encode()
    pose_t = stamp_t + ('"frame_id":"%s","pose":{"position":{"x":%%s,"y":%%s,"z":%%s},'
                        '"orientation":{"x":0.0,"y":0.0,"z":%%s,"w":%%s}}}' % S.FRAME_MAP).encode()
    state_t = stamp_t + (b'"mission_item_index":%d,"phase":"%s","commanded_speed_mps":%s,'
                         b'"position":{"latitude":%s,"longitude":%s,"altitude_rel_m":%s,"x":%s,"y":%s},'
                         b'"velocity":{"x":%s,"y":%s,"z":%s},"acceleration":{"x":%s,"y":%s,"z":%s}}')
    power_t = stamp_t + (b'"total_w":%s,"components":{"blade_w":%s,"induced_w":%s,"parasite_w":%s,"climb_w":%s},'
                         b'"thrust_to_weight":%s}')
    users_t = ",".join('{"id":%d,"snr_db":%%s,"rate_bps":%%s}' % i for i in range(n_users))
    links_t = stamp_t + ('"users":[' + users_t + '],"scheduled_user":%d,"best_user":%d}').encode()

    def messages(template: bytes, *columns) -> map:
        return map(template.__mod__, zip(sec, nsec, steps, *columns))

    fix = messages(fix_t, la, lo, alt)
    pose = messages(pose_t, x, y, z, qz, qw)
    state = messages(state_t, seq, phase, cmd, la, lo, z, x, y, vx, vy, vz, ax, ay, az)
    power = messages(power_t, total, blade, induced, parasite, climb, kappa)
    links = messages(links_t, *user_cols, sched, best)
    log_fix, log_pose, log_state, log_power, log_links = (channels[t] for t in S.PER_STEP_TOPICS)
    first = {"sec": origin_ns // 1_000_000_000, "nsec": origin_ns % 1_000_000_000}
    scene, geo = _ground_users(r, first)
    channels[S.TOPIC_GROUND_USERS](_ENCODER.encode(scene).encode(), origin_ns)
    channels[S.TOPIC_GROUND_USERS_MAP](_ENCODER.encode(geo).encode(), origin_ns)
    done = 0
    every = PROGRESS_EVERY if progress is not None else 0
    try:
        for k, t, m_fix, m_pose, m_state, m_power, m_links in zip(steps, times, fix, pose, state, power, links):
            log_fix(m_fix, t)
            log_pose(m_pose, t)
            log_state(m_state, t)
            log_power(m_power, t)
            log_links(m_links, t)
            done = k + 1
            if every and done % every == 0:
                progress(done, n)
    except KeyboardInterrupt as exc:
        exc.steps_done = done  # steps 0..done-1 are complete; the next may be partly written
        raise
    return n
