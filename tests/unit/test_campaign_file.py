"""Campaign files (gcs_tools.campaign): what is read, and a one-sentence error naming each wrong field."""

from __future__ import annotations

import pytest

from gcs_tools.campaign import CampaignError, load_campaign, parse_campaign, tasks
from tests.support import ROOT


def test_the_example_file_reads_as_a_grid_of_two_points():
    c = load_campaign(ROOT / "examples" / "campaign_sweep.toml")
    assert [p["CTL_PAPER"] for p in c.points] == [0.0, 1.0]
    assert c.base.n == 40 and c.chunk == 20 and c.base.dispersion.wind_max_m_s == 8.0
    ts = tasks(c)
    assert len(ts) == 4 and sum(t.config.n for t in ts) == 80
    assert len({t.config.seed for t in ts}) == 4  # every chunk its own seed
    assert {t.config.params["CTL_PAPER"] for t in ts if t.point == 1} == {1.0}


def test_a_random_sweep_draws_within_its_bounds_and_is_seeded():
    doc = {"campaign": {"count": 2, "seed": 3}, "sweep": {"mode": "random", "draws": 5, "MPC_XY_CRUISE": [2, 6]}}
    a, b = parse_campaign(doc), parse_campaign(doc)
    values = [p["MPC_XY_CRUISE"] for p in a.points]
    assert len(values) == 5 and all(2 <= v <= 6 for v in values) and len(set(values)) == 5
    assert values == [p["MPC_XY_CRUISE"] for p in b.points]


def test_a_mission_campaign_reads_its_plan_relative_to_the_file(tmp_path):
    f = tmp_path / "c.toml"
    (tmp_path / "m.plan").write_text((ROOT / "examples" / "out_and_back.plan").read_text())
    f.write_text('[campaign]\ncount = 2\nscenario = "mission"\nmission = "m.plan"\n')
    c = load_campaign(f)
    assert c.base.scenario == "mission" and c.base.commander == "real" and len(c.base.mission) == 3


@pytest.mark.parametrize("doc, names", [
    ({"campaign": {}, "sweeps": {}}, "[sweeps]"),
    ({}, "[campaign]"),
    ({"campaign": {"cuont": 3}}, "'cuont'"),
    ({"campaign": {"count": "many"}}, "count"),
    ({"campaign": {"count": 2.5}}, "count"),
    ({"campaign": {"count": 0}}, "count"),
    ({"campaign": {"scenario": "loop"}}, "scenario"),
    ({"campaign": {"scenario": "mission"}}, "mission"),
    ({"campaign": {"scenario": "mission", "mission": "/no/such.plan"}}, "mission"),
    ({"campaign": {"target_ned_m": [1, 2]}}, "target_ned_m"),
    ({"campaign": {}, "dispersion": {"mass": 0.1}}, "'mass'"),
    ({"campaign": {}, "dispersion": {"motor_fail_prob": 2.0}}, "motor_fail_prob"),
    ({"campaign": {}, "dispersion": {"heading_random": 1}}, "heading_random"),
    ({"campaign": {}, "dispersion": {"motor_fail_window_s": [30, 10]}}, "motor_fail_window_s"),
    ({"campaign": {}, "dispersion": {"gust_window_s": [5]}}, "gust_window_s"),
    ({"campaign": {}, "dispersion": {"sensor_noise_scale": [2, 1]}}, "sensor_noise_scale"),
    ({"campaign": {}, "dispersion": {"cg_offset_m": 0.5}}, "cg_offset_m"),
    ({"campaign": {}, "dispersion": {"gust_prob": -0.1}}, "gust_prob"),
    ({"campaign": {}, "params": {"NO_SUCH_PARAM": 1}}, "NO_SUCH_PARAM"),
    ({"campaign": {}, "params": {"MPC_XY_CRUISE": 1e9}}, "MPC_XY_CRUISE"),
    ({"campaign": {}, "sweep": {"MPC_XY_CRUISE": 3}}, "MPC_XY_CRUISE"),
    ({"campaign": {}, "sweep": {"mode": "random", "MPC_XY_CRUISE": [1, 2, 3]}}, "MPC_XY_CRUISE"),
    ({"campaign": {}, "sweep": {"mode": "latin"}}, "mode"),
])
def test_each_wrong_field_is_named(doc, names):
    with pytest.raises(CampaignError) as e:
        parse_campaign(doc)
    text = str(e.value)
    assert names in text and "\n" not in text and "Traceback" not in text


def test_a_file_that_is_not_toml_is_said_so(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[campaign\ncount = 3\n")
    with pytest.raises(CampaignError, match="not TOML"):
        load_campaign(f)
    with pytest.raises(CampaignError, match="No such file"):
        load_campaign(tmp_path / "missing.toml")


def test_every_dispersion_of_the_issue_reads_from_the_file():
    doc = {"campaign": {"count": 3}, "dispersion": {
        "cg_offset_m": 0.01, "motor_tau_rel": 0.1, "sensor_noise_scale": [0.5, 2.0], "gust_prob": 0.5,
        "gust_max_m_s": 6.0, "gust_window_s": [5.0, 15.0], "gust_duration_s": 3.0, "turbulence_m_s": 1.0}}
    d = parse_campaign(doc).base.dispersion
    assert (d.cg_offset_m, d.motor_tau_rel, d.sensor_noise_scale) == (0.01, 0.1, (0.5, 2.0))
    assert (d.gust_prob, d.gust_max_m_s, d.gust_window_s, d.gust_duration_s) == (0.5, 6.0, (5.0, 15.0), 3.0)


def test_the_interrupt_filter_drops_only_tornados_report_of_a_failed_dask_sync_callback(caplog):
    """A Ctrl-C during ``distributed.utils.sync`` makes its ``cancel`` callback fail on the client's loop
    and tornado log it with a traceback (seen once under load); the campaign filters exactly those."""
    import logging
    import threading

    from tornado.ioloop import IOLoop

    from gcs_tools.campaign import _DaskSyncInterruptFilter

    def sync():  # named as distributed's helper, whose closures tornado names "sync.<locals>.…"
        def cancel():
            raise NameError("free variable 'future' referenced before assignment")
        return cancel

    def other():
        raise RuntimeError("a real failure")

    loop_ready, done = threading.Event(), threading.Event()
    box = {}

    def serve():
        box["loop"] = IOLoop()
        loop_ready.set()
        box["loop"].start()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    loop_ready.wait()
    logger = logging.getLogger("tornado.application")
    quiet = _DaskSyncInterruptFilter()
    logger.addFilter(quiet)
    try:
        with caplog.at_level(logging.ERROR, logger="tornado.application"):
            loop = box["loop"]
            loop.add_callback(sync())
            loop.add_callback(other)
            loop.add_callback(done.set)
            done.wait(5.0)
            loop.add_callback(loop.stop)
            thread.join(5.0)
    finally:
        logger.removeFilter(quiet)
    messages = [r.getMessage() for r in caplog.records if r.name == "tornado.application"]
    assert len(messages) == 1 and "other" in messages[0], messages
