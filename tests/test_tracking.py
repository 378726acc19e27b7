"""The closed loop (geoloc.tracking) on a small simulated drive with the shipped model and the EKF: the crop is
centred on the estimator's prediction, never the ground truth; a start 3 m off is pulled in; a start with a wide
covariance is tracked lost, searched wide and recovered; faults (a missing scan, a corrupt image, missing aerial
tiles) are recorded and tracking goes on."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from train_fixtures import TINY_SIM

from geoloc.aerial import TileSource
from geoloc.config import load_config
from geoloc.estimation.ekf import EkfConfig, EkfEstimator
from geoloc.estimation.interface import InitialState
from geoloc.geometry import T_from_xy_yaw
from geoloc.io.drive import open_drive
from geoloc.model.registration import load_model
from geoloc.sim.drive import load_simulation_config, simulate_drive
from geoloc.tracking import FrameRegistrar, load_tracking_config, registration_frames, track

DRIVE = ["seed=21", "style=suburban", *[o for o in TINY_SIM if not o.startswith("duration_s")], "duration_s=12"]


@pytest.fixture(scope="module")
def sim_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("track_drive")
    simulate_drive(root, load_simulation_config("sim/default.yaml", DRIVE), progress=False)
    return root


@pytest.fixture(scope="module")
def model():
    return load_model()[0]


def run_loop(root, model, offset_xy_m=(0.0, 0.0), sigma_xy_m=1.0, cfg=None):
    drive = open_drive(root)
    gt = drive.ground_truth
    t0 = float(gt.t_s[0])
    x, y, yaw = gt.xy_yaw[0]
    T0 = T_from_xy_yaw(x + offset_xy_m[0], y + offset_xy_m[1], yaw, float(gt.T_world_body[0, 2, 3]))
    vel = (gt.T_world_body[1, :3, 3] - gt.T_world_body[0, :3, 3]) / (gt.t_s[1] - gt.t_s[0])
    initial = InitialState(T0, np.diag([sigma_xy_m**2, sigma_xy_m**2, math.radians(1.0) ** 2]), vel, 0.5)
    est = EkfEstimator(load_config(EkfConfig, "estimators/ekf.yaml"), drive.rig.T_body_imu)
    cfg = cfg or load_tracking_config()
    registrar = FrameRegistrar(model, model.cfg, drive, TileSource(root / "aerial"), cfg)
    frames = registration_frames(drive, t0, cfg.register_every_n)
    res = track(est, drive.imu, frames, registrar, initial, t0, gt.t_s)
    return drive, res


def final_error_m(drive, res) -> float:
    gt = drive.ground_truth
    i = int(np.argmin(np.abs(gt.t_s - res.causal.t_s[-1])))
    return float(np.linalg.norm(res.causal.xy_yaw[-1, :2] - gt.xy_yaw[i, :2]))


@pytest.mark.slow
def test_pulls_in_a_start_3m_off_and_crops_at_the_prediction(sim_root, model):
    drive, res = run_loop(sim_root, model, offset_xy_m=(3.0, 0.0), sigma_xy_m=3.0)
    first = res.records[0]
    gt = drive.ground_truth
    i = int(np.argmin(np.abs(gt.t_s - first.t_s)))
    # the first crop sits where the IMU carried the offset start, about 3 m from the truth
    assert np.linalg.norm(first.prior_xy_yaw[:2] - gt.xy_yaw[i, :2]) > 2.0
    counts = res.counts()
    assert counts["registrations"] == len(registration_frames(drive, float(gt.t_s[0]), 1)) >= 10
    assert counts["accepted"] >= 0.7 * counts["registrations"] and counts["skipped"] == 0
    assert final_error_m(drive, res) < 1.0, [r.status for r in res.records]
    assert len(res.measurements) == counts["accepted"]
    # the calibration's prior is the prediction's covariance plus the floor (the EKF alone gets well below it)
    floor = load_tracking_config()
    var = np.array([np.diag(r.prior_cov) for r in res.records])
    assert (var[:, :2] >= floor.prior_floor_sigma_m**2).all()
    assert (var[:, 2] >= math.radians(floor.prior_floor_sigma_deg) ** 2).all()
    assert res.causal.cov_xy_yaw[-1][0, 0] < 0.5 * floor.prior_floor_sigma_m**2


@pytest.mark.slow
def test_lost_then_recovered(sim_root, model):
    """A start 10 m off with sigma 8 m: lost from the first frame (sigma over 4 m), searched wide, recovered."""
    drive, res = run_loop(sim_root, model, offset_xy_m=(6.0, -8.0), sigma_xy_m=8.0)
    kinds = [e.kind for e in res.events]
    assert kinds[:2] == ["lost", "recovered"], res.events
    assert res.records[0].wide and "position sigma" in res.events[0].reason
    assert not res.counts()["ended_lost"]
    assert final_error_m(drive, res) < 1.5


@pytest.mark.slow
def test_faults_are_recorded_and_tracking_goes_on(sim_root, model, tmp_path):
    """A scan deleted, an image overwritten with garbage: those frames are skipped with the reason, the others
    registered. Then every aerial tile removed: every frame skipped, the EKF goes on with the IMU alone."""
    root = tmp_path / "faulty"
    shutil.copytree(sim_root, root)
    drive = open_drive(root)
    frames = [f for f in drive.frames if f.scan_path is not None]
    frames[2].scan_path.unlink()
    img = next(iter(frames[4].image_paths.values()))
    img.write_bytes(b"not a png")
    drive2, res = run_loop(root, model)
    by_frame = {r.frame: r for r in res.records}
    assert by_frame[frames[2].index].status == "skipped" and by_frame[frames[2].index].reason.startswith("missing")
    assert by_frame[frames[4].index].status == "skipped"
    assert img.name in by_frame[frames[4].index].reason
    assert sum(r.status == "accepted" for r in res.records) >= len(res.records) - 4
    # now without aerial imagery: every frame skipped, the EKF runs on the IMU
    shutil.rmtree(root / "aerial")
    (root / "aerial").mkdir()
    shutil.copy(sim_root / "aerial" / "layout.json", root / "aerial" / "layout.json")
    _, res = run_loop(root, model)
    assert all(r.status == "skipped" for r in res.records)
    faulty = {frames[2].index, frames[4].index}
    assert all("aerial imagery covers 0 %" in r.reason for r in res.records if r.frame not in faulty)
    assert np.isfinite(res.causal.T_world_body).all()


@pytest.mark.slow
def test_closed_loop_every_estimator(sim_root, model, tmp_path):
    """geoloc.experiment.closed_loop on the drive: IMU-only, the EKF and iSAM2 loops, batch on the steadier loop's
    registrations and the second pass; every registered estimator within a metre, and the registrations written and
    read back."""
    from geoloc.estimation.registry import estimator_names
    from geoloc.experiment import load_run_configs
    from geoloc.experiment.closed_loop import closed_loop_rows, run_closed_loop, write_motions, write_registrations
    from geoloc.io.generic_csv import read_measurements_csv
    from geoloc.io.odometry_csv import read_motions_csv

    drive = open_drive(sim_root)
    res = run_closed_loop(drive, model, TileSource(sim_root / "aerial"), load_run_configs(estimator_names()))
    rows = {r.label: r for r in res.runs}
    assert (
        tuple(rows)
        == closed_loop_rows()
        == ("imu_only", "ekf", "isam2_online", "isam2_smoothed", "batch", "batch_2nd_pass")
    )
    for label in closed_loop_rows()[1:]:
        assert rows[label].metrics.ape_mean_m < 1.0, (label, rows[label].metrics.ape_mean_m)
    assert rows["ekf"].extra["registration"]["accepted"] >= 8
    assert rows["batch"].extra["registrations_from"] in ("ekf", "isam2")
    assert rows["batch_2nd_pass"].extra["registration"]["registrations"] == len(res.second_pass["batch_2nd_pass"]) >= 10
    write_registrations(tmp_path, "isam2", res.loops["isam2"].records)
    back = read_measurements_csv(tmp_path / "measurements_isam2.csv")
    assert len(back) == len(res.loops["isam2"].measurements)
    lines = (tmp_path / "registrations_isam2.csv").read_text().splitlines()
    assert len(lines) == 1 + len(res.loops["isam2"].records) and lines[0].startswith("frame,t_s,status")
    # lidar odometry between the registered frames of a suburban town: most pairs give a motion, and batch got them
    loop = res.loops["isam2"]
    assert len(loop.motions) >= 0.5 * (len(loop.records) - 1), loop.motion_failures
    write_motions(tmp_path, "isam2", loop.motions)
    back_m = read_motions_csv(tmp_path / "odometry_isam2.csv")
    assert len(back_m) == len(loop.motions)
    np.testing.assert_allclose(back_m[0].T_a_b, loop.motions[0].T_a_b, atol=1e-12)
    np.testing.assert_allclose(back_m[0].cov, loop.motions[0].cov, rtol=1e-12)
    # a smoother rerun on the written registrations (no networks) gives the loop's batch again
    import json

    from runners.cli import main as cli_main

    out = tmp_path / "smooth"
    rc = cli_main(["smooth", str(sim_root), "--out", str(out), "--no-progress",
                   "--registrations", str(tmp_path / "measurements_isam2.csv"),
                   "--odometry", str(tmp_path / "odometry_isam2.csv")])  # fmt: skip
    assert rc == 0
    again = json.loads((out / "metrics.json").read_text())
    assert again["registration"] == "cached"
    assert abs(again["estimators"]["batch"]["ape_mean_m"] - rows["batch"].metrics.ape_mean_m) < 0.01


def test_batch_smooths_the_registrations_of_the_loop_that_held():
    from geoloc.experiment.closed_loop import _steadiest_loop

    class Loop:
        def __init__(self, losses, accepted):
            self._c = {"losses": losses, "accepted": accepted}

        def counts(self):
            return self._c

    assert _steadiest_loop({"ekf": Loop(0, 170), "isam2": Loop(2, 178)}, "isam2") == "ekf"
    assert _steadiest_loop({"ekf": Loop(1, 170), "isam2": Loop(1, 160)}, "isam2") == "ekf"
    assert _steadiest_loop({"ekf": Loop(0, 170), "isam2": Loop(0, 170)}, "isam2") == "isam2"
    assert _steadiest_loop({"ekf": Loop(0, 170), "isam2": Loop(0, 170)}, "ekf") == "ekf"
    assert _steadiest_loop({"ekf": Loop(3, 10)}, "isam2") == "ekf"


class _StubRegistrar:
    """Registrations without networks: the ground truth moved by ``offset(k)`` for the k-th registration, with a
    tight covariance, gated against the prior as :func:`geoloc.calibration.calibrate_volume` gates."""

    max_position_sigma_m = 12.0 / 3.0  # as FrameRegistrar's for the shipped model's search

    def __init__(self, drive, cfg, offset):
        self.cfg, self.drive, self.offset, self.k = cfg, drive, offset, 0

    def register(self, frame, prior_xy_yaw, prior_cov, wide=False, odometry_xy_yaw=None, growth_cov=None):
        from geoloc.calibration import CalibratedRegistration
        from geoloc.tracking import RegistrationRecord

        gt = self.drive.ground_truth
        i = int(np.argmin(np.abs(gt.t_s - frame.t_s)))
        z = gt.xy_yaw[i] + np.array([*self.offset(self.k), 0.0])
        self.k += 1
        R = np.diag([0.3**2, 0.3**2, math.radians(0.5) ** 2])
        e = z - prior_xy_yaw
        m2 = float(e @ np.linalg.solve(prior_cov + R, e))
        ok = m2 <= self.cfg.calibration.max_mahalanobis_sq
        c = CalibratedRegistration(z, R, R, 0.5, 0.2, 0.3, 0, True, 0.0, m2, ok, "" if ok else "far from the prior")
        return RegistrationRecord(frame.t_s, frame.index, wide, prior_xy_yaw, prior_cov,
                                  "accepted" if ok else "rejected", c.reason, c)  # fmt: skip


def test_lost_from_its_own_consistency(sim_root):
    """Registrations that jump back and forth across the road are more than their covariances and the
    prediction's allow: the loop counts itself lost from its own consistency, long before sigma or rejections in a
    row would. At 4 m every jump passes the gate at first, and the accepted ones' NIS says it; at 2.2 m the
    prediction settles on one side, every other registration is rejected, and most of the window rejected says
    it. Registrations at the truth never make it lost; outliers amid good registrations (2 of 5) do not either."""
    drive = open_drive(sim_root)
    gt = drive.ground_truth
    t0 = float(gt.t_s[0])
    vel = (gt.T_world_body[1, :3, 3] - gt.T_world_body[0, :3, 3]) / (gt.t_s[1] - gt.t_s[0])
    initial = InitialState(gt.T_world_body[0], np.diag([0.5, 0.5, math.radians(1.0) ** 2]), vel, 0.5)
    cfg = load_tracking_config(overrides=["odometry.enabled=false"])
    frames = registration_frames(drive, t0, 1)
    cases = {
        "jumping 4 m": lambda k: (0.0, 4.0 * (-1) ** k),
        "jumping 2.2 m": lambda k: (0.0, 2.2 * (-1) ** k),
        "truth": lambda k: (0.0, 0.0),
        "2 outliers in 5": lambda k: (0.0, 12.0 if k % 5 in (1, 3) else 0.0),
    }
    runs = {}
    for name, offset in cases.items():
        est = EkfEstimator(load_config(EkfConfig, "estimators/ekf.yaml"), drive.rig.T_body_imu)
        runs[name] = track(est, drive.imu, frames, _StubRegistrar(drive, cfg, offset), initial, t0)
    for name, why in (("jumping 4 m", "inconsistent"), ("jumping 2.2 m", "of the last 5 registrations rejected")):
        lost = [e for e in runs[name].events if e.kind == "lost"]
        assert lost and why in lost[0].reason, (name, runs[name].events)
        first = next(r for r in runs[name].records if r.t_s >= lost[0].t_s)
        assert sum(r.status == "rejected" for r in runs[name].records if r.t_s < first.t_s) < cfg.lost.max_rejections
    assert not runs["2 outliers in 5"].events, runs["2 outliers in 5"].events
    assert runs["2 outliers in 5"].counts()["rejected"] >= 2
    assert not runs["truth"].events


@pytest.mark.slow
def test_accumulated_registrations_are_fused_once_per_frame(sim_root, model):
    """With accumulation (tracking.accumulate_s), an accumulated registration is fused with R times the frames in
    its grid (tracking.shared_frames_once) while its record keeps the calibration's R; off: fused as calibrated."""
    from dataclasses import replace

    cfg = replace(load_tracking_config(), accumulate_s=3.0)
    for once in (True, False):
        _, res = run_loop(sim_root, model, cfg=replace(cfg, shared_frames_once=once))
        acc = [r for r in res.records if r.status == "accepted" and r.accumulated > 0]
        assert len(acc) >= 3, "no accumulated registration was accepted"
        for r in acc:
            k = (1 + r.accumulated) if once else 1
            np.testing.assert_allclose(r.measurement.cov, r.calibrated.cov * k, rtol=1e-12)


def test_streaming_tracker_live_frames_answer_as_the_drive_loop(sim_root, model):
    """A vehicle pushing IMU chunks and in-memory frames gets the same poses as track() on the recorded drive,
    each with latitude, longitude, bearing and sigmas through the anchor, and its latency."""
    from geoloc.geo import LocalFrame, yaw_rad_to_bearing_deg
    from geoloc.streaming import StreamingTracker
    from geoloc.types import ImuSamples, LiveFrame

    drive, ref = run_loop(sim_root, model)
    gt = drive.ground_truth
    t0 = float(gt.t_s[0])
    x, y, yaw = gt.xy_yaw[0]
    vel = (gt.T_world_body[1, :3, 3] - gt.T_world_body[0, :3, 3]) / (gt.t_s[1] - gt.t_s[0])
    initial = InitialState(T_from_xy_yaw(x, y, yaw, float(gt.T_world_body[0, 2, 3])),
                           np.diag([1.0, 1.0, math.radians(1.0) ** 2]), vel, 0.5)  # fmt: skip
    est = EkfEstimator(load_config(EkfConfig, "estimators/ekf.yaml"), drive.rig.T_body_imu)
    cfg = load_tracking_config()
    registrar = FrameRegistrar.live(model, drive.rig, drive.anchor, TileSource(sim_root / "aerial"), cfg)
    tracker = StreamingTracker(est, registrar, initial, t0)
    frames = {float(f.t_s): f for f in registration_frames(drive, t0, cfg.register_every_n)}
    epochs = np.unique(np.concatenate([list(frames), gt.t_s]))
    epochs = epochs[epochs > t0]
    imu, j = drive.imu, 0
    outs = []
    for t in epochs:
        k = int(np.searchsorted(imu.t_s, t, side="right"))
        for a in range(j, k, 7):  # the IMU as it arrives, in small chunks
            b = min(a + 7, k)
            tracker.push_imu(ImuSamples(imu.t_s[a:b], imu.accel_mps2[a:b], imu.gyro_radps[a:b]))
        j = k
        f = frames.get(float(t))
        if f is None:
            tracker.advance(float(t))
            continue
        live = LiveFrame(f.index, f.t_s, {c: f.load_image(c) for c in f.cameras}, f.load_scan())
        outs.append(tracker.push_frame(live))
    res = tracker.result()
    np.testing.assert_allclose(res.causal.T_world_body, ref.causal.T_world_body, atol=1e-9)
    assert [r.status for r in res.records] == [r.status for r in ref.records]
    local = LocalFrame(drive.anchor)
    for out in outs:
        lat, lon = local.to_geo(*out.T_world_body[:2, 3])
        assert out.lat_deg == pytest.approx(float(lat), abs=1e-12) and out.lon_deg == pytest.approx(float(lon))
        yaw = math.atan2(out.T_world_body[1, 0], out.T_world_body[0, 0])
        assert out.bearing_deg == pytest.approx(float(yaw_rad_to_bearing_deg(yaw)))
        assert out.sigma_east_m == pytest.approx(math.sqrt(out.cov_xy_yaw[0, 0]))
        assert out.latency_s > 0 and out.registration is not None
    assert res.counts()["latency_mean_s"] > 0
    with pytest.raises(ValueError, match="not after the last epoch"):
        tracker.push_frame(live)
    with pytest.raises(ValueError, match="not after the last pushed"):
        tracker.push_imu(ImuSamples(np.array([t0 + 0.5]), imu.accel_mps2[:1], imu.gyro_radps[:1]))


def test_the_lost_threshold_follows_the_search(sim_root, model):
    """lost.max_position_sigma_m None: the model's search radius over lost.search_n_sigma (4 m for the shipped
    12 m); a number overrides it."""
    from dataclasses import replace

    from geoloc.tracking import FrameRegistrar

    drive = open_drive(sim_root)
    cfg = load_tracking_config()
    reg = FrameRegistrar(model, model.cfg, drive, TileSource(sim_root / "aerial"), cfg)
    assert reg.max_position_sigma_m == pytest.approx(model.cfg.search_radius_m / 3.0)
    narrow = replace(model.cfg, search_radius_m=6.0)
    assert FrameRegistrar(model, narrow, drive, TileSource(sim_root / "aerial"), cfg).max_position_sigma_m == 2.0
    fixed = replace(cfg, lost=replace(cfg.lost, max_position_sigma_m=7.5))
    assert FrameRegistrar(model, model.cfg, drive, TileSource(sim_root / "aerial"), fixed).max_position_sigma_m == 7.5


def test_a_wide_registration_must_stand_out_more(sim_root, model):
    """While lost, a registration the calibration accepts is rejected when its prominence is under
    lost.wide_min_prominence; the normal search keeps the calibration's threshold."""
    from dataclasses import replace

    drive = open_drive(sim_root)
    gt = drive.ground_truth
    frame = drive.frames[3]
    i = gt.index_at(frame.t_s, 0.05)
    prior = gt.xy_yaw[i] + np.array([3.0, -2.0, math.radians(2.0)])
    cfg = load_tracking_config()
    prior_cov = np.diag([8.0**2, 8.0**2, math.radians(6.7) ** 2])
    status = {}
    for threshold in (0.0, 2.0):
        c = replace(cfg, lost=replace(cfg.lost, wide_min_prominence=threshold))
        reg = FrameRegistrar(model, model.cfg, drive, TileSource(sim_root / "aerial"), c)
        for wide in (True, False):
            rec = reg.register(frame, prior, prior_cov, wide=wide)
            status[threshold, wide] = (rec.status, rec.reason)
    assert status[0.0, True][0] == "accepted" and status[0.0, False][0] == "accepted", status
    assert status[2.0, True][0] == "rejected" and "wide_min_prominence" in status[2.0, True][1], status
    assert status[2.0, False][0] == "accepted", status


@pytest.mark.parametrize("estimator", ["ekf", "isam2"])
def test_a_recovery_relocalizes_the_estimator(sim_root, estimator):
    """lost.relocalize: 15 m off while claiming 0.7 m, without the estimators' own resets (and a lost threshold
    on sigma out of reach): the registrations at the truth are rejected until the loop counts itself lost, and
    the wide search accepts the next one. The estimator judges it against the same widened prior
    (Estimator.relocalize) and takes it; without that (the default), its own gate turns away the registration that
    ended the loss, and it stays off (or, fused against small marginals, leaves the truth again) while the loop
    counts itself found."""
    from dataclasses import replace

    from geoloc.estimation.registry import build, load_estimator_config

    drive = open_drive(sim_root)
    gt = drive.ground_truth
    t0 = float(gt.t_s[0])
    vel = (gt.T_world_body[1, :3, 3] - gt.T_world_body[0, :3, 3]) / (gt.t_s[1] - gt.t_s[0])
    T0 = gt.T_world_body[0].copy()
    T0[0, 3] += 15.0
    initial = InitialState(T0, np.diag([0.5, 0.5, math.radians(1.0) ** 2]), vel, 0.05)
    cfg = load_tracking_config(overrides=["odometry.enabled=false", "lost.relocalize=true"])
    frames = registration_frames(drive, t0, 1)
    reset = "reset_after_s=0" if estimator == "ekf" else "isam2.reset_after_s=0"
    est_cfg = load_estimator_config(estimator, overrides=[reset])
    errors = {}
    for relocalize in (True, False):
        if not relocalize:
            cfg = replace(cfg, lost=replace(cfg.lost, relocalize=False))
        est = build(estimator, est_cfg, drive.rig.T_body_imu)
        registrar = _StubRegistrar(drive, cfg, lambda k: (0.0, 0.0))
        registrar.max_position_sigma_m = 30.0
        res = track(est, drive.imu, frames, registrar, initial, t0)
        assert [e.kind for e in res.events][:2] == ["lost", "recovered"], res.events
        assert "rejected in a row" in res.events[0].reason, res.events
        t_found = res.events[1].t_s
        after = (res.causal.t_s >= t_found) & (res.causal.t_s <= t_found + 4.0)
        i = [gt.index_at(t, 0.05) for t in res.causal.t_s[after]]
        errors[relocalize] = np.linalg.norm(res.causal.xy_yaw[after, :2] - gt.xy_yaw[i, :2], axis=1)
    assert errors[True].max() < 1.0 and errors[False].max() > 10.0, errors
