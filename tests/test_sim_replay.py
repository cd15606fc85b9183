"""Replay and its flight log: schemas, timestamps, energy, the indexed reader, interruption, the paper's EE."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from mavlink_bridge import export_mission, load_mission
from planner.params import load_scenario
from planner.plan import save_plan
from planner.power import level_flight_power
from sim import schemas as S
from sim.log import Attachment, ReplayInterrupted, write_log
from sim.replay import replay
from sim.vehicle import VehicleConfig
from test_sim_vehicle import make_mission

ORIGIN_NS = 1_700_000_000_123_456_789


@pytest.fixture(scope="module")
def paper_files(tmp_path_factory):
    """The paper's GPECM plan (solved once), its exported mission, both as files."""
    from planner.optimiser import optimise

    folder = tmp_path_factory.mktemp("paper")
    plan = optimise(load_scenario())
    save_plan(plan, folder / "plan.json")
    export_mission(plan, folder / "paper.waypoints")
    return plan, folder / "paper.waypoints", folder / "plan.json"


@pytest.fixture(scope="module")
def paper_log(paper_files, tmp_path_factory):
    plan, mission_path, plan_path = paper_files
    r = replay(load_mission(mission_path), plan, config=VehicleConfig())  # the ideal vehicle: what the plan could be
    out = tmp_path_factory.mktemp("log") / "flight.mcap"
    res = write_log(r, out, ORIGIN_NS, Attachment(mission_path.name, "text/plain", mission_path.read_bytes()),
                    Attachment(plan_path.name, "application/json", plan_path.read_bytes()))
    return r, res, out


def read_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        atts = {a.name: a.data for a in reader.iter_attachments()}
        msgs = [(schema, channel, message) for schema, channel, message in reader.iter_messages(log_time_order=True)]
        header = reader.get_header()
    return header, summary, meta, atts, msgs


def test_the_ideal_vehicle_delivers_the_paper_plans_ee_within_a_few_percent(paper_log):
    r, res, _ = paper_log
    planned, flown = res["ee_planned_bits_per_joule"], res["ee_flown_bits_per_joule"]
    print(f"paper mission: EE planned {planned:.1f} bit/J, flown {flown:.1f} bit/J ({100 * (flown / planned - 1):+.2f} %)")
    assert abs(flown / planned - 1) < 0.06
    assert sum(res["ee_difference_terms"].values()) == pytest.approx(flown - planned, rel=1e-9)
    assert res["max_path_error_m"] < 3.0  # export tolerance 1 m + corner cut within WPNAV_RADIUS 2 m
    assert res["mission_time_s"] == pytest.approx(150.0, abs=6.0)


def test_log_reads_back_with_the_indexed_reader(paper_log):
    r, _, path = paper_log
    header, summary, meta, _, msgs = read_all(path)
    # The default writer is foxglove-sdk, which names itself in the header; the product and
    # version are in the run metadata (sim/log.py says why).
    assert header.profile == S.PROFILE and header.library.startswith("foxglove-sdk-python/")
    assert meta[S.METADATA_RUN]["sim_version"]
    assert summary is not None and summary.chunk_indexes and summary.statistics.message_count == len(msgs)
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    for topic in S.PER_STEP_TOPICS:
        assert counts[topic] == r.n_steps
    assert counts[S.TOPIC_GROUND_USERS] == 1
    assert meta[S.METADATA_RUN]["n_steps"] == str(r.n_steps) and meta[S.METADATA_RUN]["status"] == "complete"
    for chunk in summary.chunk_indexes:
        assert chunk.compression in ("zstd", "lz4", "")


def test_every_message_validates_against_its_channel_schema(paper_log):
    from jsonschema import Draft202012Validator

    _, _, path = paper_log
    _, summary, _, _, msgs = read_all(path)
    validators = {}
    for schema in summary.schemas.values():
        assert schema.encoding == S.SCHEMA_ENCODING
        parsed = json.loads(schema.data)
        assert parsed["title"] == schema.name
        Draft202012Validator.check_schema(parsed)
        validators[schema.id] = Draft202012Validator(parsed)
        _check_schema_style(parsed)
    for i, (schema, channel, message) in enumerate(msgs):
        assert channel.message_encoding == S.MESSAGE_ENCODING
        if i % 7 and channel.topic not in (S.TOPIC_GROUND_USERS, S.TOPIC_GROUND_USERS_MAP):
            continue  # every 7th per-step message: the schema check is the slow part
        validators[schema.id].validate(json.loads(message.data))


def test_the_schema_check_catches_a_wrong_message():
    """The validator is not vacuous: a message missing a field, or with a string for a number, fails."""
    from jsonschema import Draft202012Validator, ValidationError

    good = {"timestamp": {"sec": 1, "nsec": 0}, "step": 0, "mission_item_index": 2, "phase": "mission",
            "commanded_speed_mps": 10.0,
            "position": {"latitude": -35.0, "longitude": 149.0, "altitude_rel_m": 100.0, "x": 0.0, "y": 0.0},
            "velocity": {"x": 0.0, "y": 0.0, "z": 0.0}, "acceleration": {"x": 0.0, "y": 0.0, "z": 0.0}}
    v = Draft202012Validator(S.STATE)
    v.validate(good)
    for bad in ({**good, "position": {**good["position"], "altitude_rel_m": "100"}},
                {k: x for k, x in good.items() if k != "velocity"}, {**good, "phase": "cruise"}):
        with pytest.raises(ValidationError):
            v.validate(bad)


def _check_schema_style(node):
    if isinstance(node, dict):
        if "properties" in node or "required" in node:
            assert node.get("type") == "object"
        if "type" in node:
            assert isinstance(node["type"], str) and node["type"] != "null"
        for v in node.values():
            _check_schema_style(v)
    elif isinstance(node, list):
        for v in node:
            _check_schema_style(v)


def test_timestamps_are_integer_ns_from_a_real_origin_and_match_the_embedded_stamp(paper_log):
    r, _, path = paper_log
    _, _, meta, _, msgs = read_all(path)
    dt_ns = int(meta[S.METADATA_RUN]["dt_ns"])
    assert int(meta[S.METADATA_RUN]["time_origin_unix_ns"]) == ORIGIN_NS
    for _, channel, message in msgs[::11]:
        assert message.log_time == message.publish_time
        body = json.loads(message.data)
        if "step" in body:
            assert message.log_time == ORIGIN_NS + body["step"] * dt_ns
        stamp = body.get("timestamp") or body["entities"][0]["timestamp"] if channel.topic == S.TOPIC_GROUND_USERS \
            else body.get("timestamp")
        if stamp is not None:
            assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == message.log_time


def test_energy_in_the_metadata_equals_the_integral_of_the_power_messages(paper_log):
    _, res, path = paper_log
    _, _, meta, _, msgs = read_all(path)
    results = meta[S.METADATA_RESULTS]
    dt = float(meta[S.METADATA_RUN]["dt_s"])
    power = [json.loads(m.data) for _, c, m in msgs if c.topic == S.TOPIC_POWER]
    assert results["energy_integration"] == "rectangle_left"
    assert float(results["energy_j"]) == pytest.approx(sum(p["total_w"] for p in power) * dt, rel=1e-12)
    for p in power[::50]:
        assert sum(p["components"].values()) == p["total_w"]
    for key in ("flight_time_s", "ee_flown_bits_per_joule", "ee_planned_bits_per_joule"):
        assert key in results and all(isinstance(v, str) for v in results.values())


def test_mission_and_plan_are_attached_byte_for_byte(paper_files, paper_log):
    _, mission_path, plan_path = paper_files
    _, _, meta, atts, _ = read_all(paper_log[2])
    run = meta[S.METADATA_RUN]
    assert atts[run["mission_attachment"]] == mission_path.read_bytes()
    assert atts[run["planner_attachment"]] == plan_path.read_bytes()


def test_straight_constant_speed_leg_logs_the_closed_form_power(tmp_path):
    scenario = load_scenario()
    af = scenario.airframe
    speed = 12.0
    r = replay(make_mission([(0, 0), (1500, 0)], speeds=[None, speed], alt=100.0), scenario=scenario,
               config=VehicleConfig(), accel_mps2=2.5)
    v = np.linalg.norm(r.flight.velocity_mps[:, :2], axis=1)
    cruise = (np.abs(v - speed) < 1e-12) & (np.linalg.norm(r.flight.acceleration_mps2, axis=1) == 0)
    assert np.sum(cruise) > 1000
    # GPECM in level flight: kappa = sqrt(1 + (rho S_FP v^2 / 2W)^2), the fuselage drag tilts the thrust.
    kappa = np.sqrt(1 + (0.5 * af.air_density_kgpm3 * af.flat_plate_area_m2 * speed ** 2 / af.weight_n) ** 2)
    b = speed ** 2 / (2 * af.hover_induced_velocity_mps ** 2)
    closed = (af.blade_power_w * (1 + 3 * speed ** 2 / af.tip_speed_mps ** 2)
              + af.induced_power_w * kappa * np.sqrt(np.sqrt(kappa ** 2 + b ** 2) - b)
              + af.parasite_coefficient * speed ** 3)
    assert r.total_w[cruise] == pytest.approx(np.full(np.sum(cruise), closed), rel=1e-12)
    assert r.total_w[cruise] == pytest.approx(float(level_flight_power(af, speed)), rel=1e-3)  # Zeng's kappa = 1
    assert np.all(r.climb_w[cruise] == 0)


def test_climb_power_is_weight_times_climb_rate():
    scenario = load_scenario()
    r = replay(make_mission([(0, 0), (10, 0)], speeds=[None, 5], alt=50.0), scenario=scenario, accel_mps2=2.5)
    climbing = r.flight.in_phase("takeoff") & (r.flight.velocity_mps[:, 2] > 0)
    assert r.climb_w[climbing] == pytest.approx(scenario.airframe.weight_n * r.flight.velocity_mps[climbing, 2])
    assert np.all(r.climb_w[r.flight.in_phase("landing")] == 0)


def test_an_interrupted_replay_leaves_no_file_claiming_completeness(tmp_path):
    r = replay(make_mission([(0, 0), (300, 0), (300, 300)], speeds=[None, 10, 10]), accel_mps2=2.5)
    out = tmp_path / "flight.mcap"
    seen = []

    def interrupt(k, n):
        seen.append(out.exists() or any(tmp_path.glob("flight.mcap")))  # nothing under the final name yet
        if k >= 1000:
            raise KeyboardInterrupt

    with pytest.raises(ReplayInterrupted) as info:
        write_log(r, out, ORIGIN_NS, progress=interrupt)
    assert not any(seen)
    assert info.value.steps == 1000 < r.n_steps
    _, summary, meta, _, msgs = read_all(out)
    assert summary is not None and summary.chunk_indexes  # finished and indexed
    assert meta[S.METADATA_RUN]["status"] == "interrupted" and meta[S.METADATA_RESULTS]["status"] == "interrupted"
    assert meta[S.METADATA_RUN]["n_steps"] == "1000"
    power = [json.loads(m.data)["total_w"] for _, c, m in msgs if c.topic == S.TOPIC_POWER]
    assert float(meta[S.METADATA_RESULTS]["energy_j"]) == pytest.approx(sum(power[:1000]) * r.flight.dt_s, rel=1e-12)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]  # no temporary left


def test_a_failed_replay_leaves_no_file_at_all(tmp_path):
    r = replay(make_mission([(0, 0), (100, 0)], speeds=[None, 10]), accel_mps2=2.5)

    def fail(k, n):
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        write_log(r, tmp_path / "flight.mcap", ORIGIN_NS, progress=fail)
    assert list(tmp_path.iterdir()) == []


def test_without_a_plan_the_best_schedule_is_served():
    r = replay(make_mission([(0, 0), (300, -100), (500, 400), (100, 700), (-300, 400), (0, 0)],
                            speeds=[None, 15, 15, 15, 15, 15], alt=100.0), accel_mps2=2.5)
    mission = r.flight.in_phase("mission")
    assert np.all(r.scheduled == r.best)
    assert set(np.unique(r.scheduled[mission])) == {0, 1, 2, 3}
    assert np.all(r.scheduled[~mission] == -1)
    assert "ee_planned_bits_per_joule" not in r.results


def _read_records(path):
    """Everything a reader sees in a log, writer-independent: header, summary, metadata, attachments, messages."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        meta = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        atts = [(a.name, a.media_type, a.log_time, a.create_time, a.data) for a in reader.iter_attachments()]
        msgs = [(c.topic, c.message_encoding, s.name, s.encoding, s.data, m.log_time, m.publish_time, m.data)
                for s, c, m in reader.iter_messages(log_time_order=True)]
    return header, summary, meta, atts, msgs


def test_float_text_reads_back_as_the_same_float_with_and_without_orjson(monkeypatch):
    import sim.log as L

    values = np.array([0.0, -0.0, 1.0, 0.1, 1e-7, 5e-324, 1e16, 1.7976931348623157e308, -123.456, 2 / 3])
    fast = L._floats(values)
    monkeypatch.setattr(L, "_orjson", None)
    slow = L._floats(values)
    assert slow == [repr(v).encode() for v in values.tolist()]  # what json.dumps writes
    for text in (fast, slow):
        back = [json.loads(t) for t in text]
        assert back == values.tolist() and list(np.signbit(back)) == list(np.signbit(values))
    assert L._floats(np.zeros(0)) == []


def test_without_orjson_the_log_holds_the_same_messages(tmp_path, monkeypatch):
    import sim.log as L

    short = replay(make_mission([(0, 0), (200, 0), (200, 200)], speeds=[None, 10, 10]), accel_mps2=2.5)
    write_log(short, tmp_path / "fast.mcap", ORIGIN_NS)
    monkeypatch.setattr(L, "_orjson", None)
    write_log(short, tmp_path / "slow.mcap", ORIGIN_NS)
    fast, slow = _read_records(tmp_path / "fast.mcap")[4], _read_records(tmp_path / "slow.mcap")[4]
    assert len(fast) == len(slow) == 5 * short.n_steps + 2
    for a, b in zip(fast, slow):
        assert a[:7] == b[:7] and json.loads(a[7]) == json.loads(b[7])


def test_an_unknown_writer_or_compression_is_refused_and_leaves_nothing(tmp_path):
    from planner.errors import OutputError

    r = replay(make_mission([(0, 0), (100, 0)], speeds=[None, 10]), accel_mps2=2.5)
    with pytest.raises(OutputError, match="writer"):
        write_log(r, tmp_path / "flight.mcap", ORIGIN_NS, writer="rosbag")
    with pytest.raises(OutputError, match="compression"):
        write_log(r, tmp_path / "flight.mcap", ORIGIN_NS, compression="gzip")
    assert list(tmp_path.iterdir()) == []


def test_the_mcap_writer_writes_the_same_log_but_for_the_header_library(paper_files, paper_log, tmp_path):
    _, mission_path, plan_path = paper_files
    r, res, path = paper_log
    out = tmp_path / "flight.mcap"
    res_fx = write_log(r, out, ORIGIN_NS, Attachment(mission_path.name, "text/plain", mission_path.read_bytes()),
                       Attachment(plan_path.name, "application/json", plan_path.read_bytes()), writer="mcap")
    assert res_fx == res
    h0, s0, meta0, atts0, msgs0 = _read_records(path)
    h1, s1, meta1, atts1, msgs1 = _read_records(out)
    assert h1.profile == S.PROFILE == h0.profile
    assert h0.library.startswith("foxglove-sdk-python/")  # fixed by the SDK: not the product's name
    assert h1.library.startswith("uav-ee-planner sim ")
    assert meta1 == meta0 and atts1 == atts0 and msgs1 == msgs0  # byte for byte, in log-time order
    assert s1.chunk_indexes and {c.compression for c in s1.chunk_indexes} == {c.compression for c in s0.chunk_indexes}
    assert len(s1.attachment_indexes) == 2 and len(s1.metadata_indexes) == 2
    assert s1.statistics.message_count == s0.statistics.message_count == len(msgs0)
    assert sorted(c.topic for c in s1.channels.values()) == sorted(S.CHANNELS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]


def test_the_foxglove_writer_finishes_an_interrupted_replay_and_removes_a_failed_one(tmp_path):
    r = replay(make_mission([(0, 0), (300, 0), (300, 300)], speeds=[None, 10, 10]), accel_mps2=2.5)
    out = tmp_path / "flight.mcap"

    def interrupt(k, n):
        assert not out.exists()
        if k >= 1000:
            raise KeyboardInterrupt

    with pytest.raises(ReplayInterrupted) as info:
        write_log(r, out, ORIGIN_NS, progress=interrupt, writer="foxglove")
    assert info.value.steps == 1000
    _, summary, meta, _, msgs = read_all(out)
    assert summary is not None and summary.chunk_indexes
    assert meta[S.METADATA_RUN]["status"] == "interrupted" and meta[S.METADATA_RUN]["n_steps"] == "1000"
    power = [json.loads(m.data)["total_w"] for _, c, m in msgs if c.topic == S.TOPIC_POWER]
    assert len(power) == 1000
    assert float(meta[S.METADATA_RESULTS]["energy_j"]) == pytest.approx(sum(power) * r.flight.dt_s, rel=1e-12)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]

    def fail(k, n):
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        write_log(r, tmp_path / "other.mcap", ORIGIN_NS, progress=fail, writer="foxglove")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]


def _farthest_brute(points, line):
    """Every point against every segment: the definition the fast search must agree with."""
    if len(line) == 1:
        return float(np.max(np.hypot(*(points - line[0]).T)))
    a, d = line[:-1], np.diff(line, axis=0)
    dd = np.maximum(np.einsum("ij,ij->i", d, d), 1e-18)
    rel = points[:, None, :] - a[None]
    u = np.clip(np.einsum("nmj,mj->nm", rel, d) / dd[None], 0.0, 1.0)
    return float(np.max(np.min(np.linalg.norm(rel - u[..., None] * d[None], axis=-1), axis=1)))


@pytest.mark.parametrize("seed", range(40))
def test_deviation_search_is_exact(seed):
    from sim.replay import _farthest_from_polyline, max_deviation_m

    rng = np.random.default_rng(seed)
    m, n = int(rng.integers(1, 40)), int(rng.integers(1, 300))
    line = np.cumsum(rng.normal(0.0, [0.01, 0.1, 1.0, 10.0, 50.0][seed % 5], (m, 2)), axis=0)
    if m > 6:
        line[3:6] = line[2]  # repeated positions: zero-length segments
    pts = line[rng.integers(0, m, n)] + rng.normal(0.0, 0.1 if seed % 2 else 20.0, (n, 2))
    assert _farthest_from_polyline(pts, line) == pytest.approx(_farthest_brute(pts, line), abs=1e-9)
    assert max_deviation_m(pts, line) == pytest.approx(max(_farthest_brute(pts, line), _farthest_brute(line, pts)),
                                                       abs=1e-9)
