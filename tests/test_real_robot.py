"""The real-robot level: what a real WAM adds to its model, each effect its own switch.

The level ``real`` of the shipped preset is ``harsh``'s ball and camera plus, on the robot
side, model error, encoder-quantized positions, filtered velocity estimates, actuation delay
and torque noise (``data/bouncing.toml``).  Held here: the sensor against a hand computation
and against SciPy's own bilinear low-pass; every effect switched on alone changes the
episode and no effect at all is ``harsh`` to the bit; the level is no easier than ``harsh``
for the oracle; the bad sizes are refused when the preset loads, with the TOML key.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from prioctl.errors import PrioctlError
from prioctl.preset import EFFECTS, Preset, load_preset
from prioctl.sim.bouncing import BouncingEpisode, OracleController
from prioctl.sim.sensing import JointSensor, quantize

# -- the sensor -------------------------------------------------------------------------------


def test_encoder_quantization_of_a_known_trajectory_equals_a_hand_computation() -> None:
    # 4096 counts per revolution: one count is 2π/4096 = 1.5339808e-3 rad
    step = 2 * math.pi / 4096
    q = np.array([0.0, 0.0008, 0.0016, 0.0024, 0.0031, -0.0008, -0.0023, 1.0])
    # q / step = 0, 0.5215, 1.0430, 1.5646, 2.0209, -0.5215, -1.4994, 651.90: nearest counts
    counts = np.array([0, 1, 1, 2, 2, -1, -1, 652])
    np.testing.assert_allclose(quantize(q, 4096), counts * step, rtol=0, atol=1e-15)
    # per joint: joint 0 with 4096 counts, joint 1 with 4096 × 42 (the WAM's J1)
    fine = 2 * math.pi / (4096 * 42)
    got = quantize(np.array([0.0031, 0.0031]), np.array([4096, 4096 * 42]))
    np.testing.assert_allclose(got, [2 * step, round(0.0031 / fine) * fine], atol=1e-15)
    assert round(0.0031 / fine) == 85  # 0.0031 / 3.6523e-5 = 84.88


def test_the_velocity_estimate_is_the_bilinear_low_pass_of_the_differenced_counts() -> None:
    from scipy import signal

    dt, omega, counts = 0.002, 180.0, 4096 * 9.7
    t = np.arange(400) * dt
    q = 0.3 * np.sin(2 * np.pi * 1.5 * t) + 0.1 * t  # a known joint trajectory [rad]
    qd = 0.3 * 2 * np.pi * 1.5 * np.cos(2 * np.pi * 1.5 * t) + 0.1
    sensor = JointSensor(1, dt, counts=counts, omega=omega)
    sensor.reset(q[:1])
    est = np.array([sensor.update(q[k : k + 1], qd[k : k + 1])[1][0] for k in range(1, t.size)])
    # SciPy's own discretization of ω/(s + ω) on the backward differences of the counts
    qq = quantize(q, counts)
    rate = np.diff(qq) / dt
    b, a = signal.bilinear([omega], [1.0, omega], fs=1 / dt)
    np.testing.assert_allclose(est, signal.lfilter(b, a, rate), rtol=1e-9, atol=1e-9)
    # the estimate lags the true velocity by about 1/ω (+ half a period of the difference)
    lag = 1 / omega + dt / 2
    shifted = np.interp(t[1:] - lag, t, qd)
    late = slice(100, None)  # after the start transient
    assert np.sqrt(np.mean((est[late] - shifted[late]) ** 2)) < 0.2 * np.sqrt(
        np.mean((est[late] - qd[1:][late]) ** 2)
    )


def test_a_sensor_with_nothing_switched_on_reads_the_exact_state() -> None:
    sensor = JointSensor(3, 0.002)
    assert not sensor.active
    q, qd = np.array([0.1, -0.2, 0.3]), np.array([1.0, 2.0, -3.0])
    sensor.reset(q)
    got_q, got_qd = sensor.update(q, qd)
    np.testing.assert_array_equal(got_q, q)
    np.testing.assert_array_equal(got_qd, qd)


# -- the level in episodes ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def episode(preset: Preset) -> BouncingEpisode:
    return BouncingEpisode(preset)


def _play(episode: BouncingEpisode, level, k: int = 0, cap: int = 3):  # type: ignore[no-untyped-def]
    oracle = OracleController(episode.preset, episode.stack)
    return episode.run(oracle, seed=0, episode=k, cap=cap, level=level, keep_trajectory=True)


def test_the_real_level_switches_every_effect_it_declares(preset: Preset) -> None:
    real = preset.evaluation.level("real")
    on = {e for e in EFFECTS if real.on(e)}
    assert on == {
        "mass_error",
        "inertia_error",
        "encoder",
        "velocity_filter",
        "delay",
        "torque_noise",
    }
    # damping and friction are declared (their sizes kept) and switched off
    assert real.declared("damping") and real.declared("friction")
    assert not real.on("damping") and not real.on("friction")
    # the ball and camera are harsh's
    harsh = preset.evaluation.level("harsh")
    for key in ("tilt", "restitution", "camera_noise", "latency"):
        assert getattr(real, key) == getattr(harsh, key), key


def test_no_effect_switched_on_is_the_base_level_to_the_bit(
    episode: BouncingEpisode, preset: Preset
) -> None:
    real = preset.evaluation.level("real").with_effects(set())
    a, b = _play(episode, real), _play(episode, preset.evaluation.level("harsh"))
    assert (a.hits, a.hit_times, a.task_sq) == (b.hits, b.hit_times, b.task_sq)
    np.testing.assert_array_equal(a.trajectory["q"], b.trajectory["q"])


@pytest.mark.parametrize("effect", sorted(EFFECTS))
def test_each_effect_switched_on_alone_changes_the_episode(
    episode: BouncingEpisode, preset: Preset, effect: str
) -> None:
    real = preset.evaluation.level("real")
    base = _play(episode, real.with_effects(set()))
    alone = _play(episode, real.with_effects({effect}))
    n = min(len(base.trajectory["q"]), len(alone.trajectory["q"]))
    gap = np.max(np.abs(base.trajectory["q"][:n] - alone.trajectory["q"][:n]))
    assert gap > 1e-6, f"{effect} alone left the joint trajectory as it was"
    # and twice the same: every draw (model error, torque noise) comes from the seed
    again = _play(episode, real.with_effects({effect}))
    np.testing.assert_array_equal(alone.trajectory["q"], again.trajectory["q"])


@pytest.mark.slow
def test_the_oracle_scores_no_more_at_the_real_level_than_at_harsh(
    episode: BouncingEpisode, preset: Preset
) -> None:
    oracle = OracleController(preset, episode.stack)
    hits = {
        name: [
            episode.run(oracle, seed=0, episode=k, cap=30, level=preset.evaluation.level(name)).hits
            for k in range(20)
        ]
        for name in ("harsh", "real")
    }
    assert np.mean(hits["real"]) <= np.mean(hits["harsh"]), hits


# -- bad input ------------------------------------------------------------------------------------


def _preset_with(tmp_path: Path, level_lines: str) -> Path:
    src = load_preset()
    text = src.path.read_text(encoding="utf-8")
    text = text.replace("[ball]", f"[eval.levels.bad]\n{level_lines}\n\n[ball]")
    out = tmp_path / "bad.toml"
    out.write_text(text, encoding="utf-8")
    for name in ("wam7.xml", "bouncing_scene.xml"):
        (tmp_path / name).write_text((src.path.parent / name).read_text(encoding="utf-8"))
    return out


@pytest.mark.parametrize(
    ("lines", "key"),
    [
        ('effects = ["delay", "backlash"]\ndelay = 2', "[eval.levels.bad].effects"),
        ("encoder_resolution = -4096", "[eval.levels.bad].encoder_resolution"),
        ("encoder_resolution = [4096, 4096]", "[eval.levels.bad].encoder_resolution"),
        ("encoder_resolution = 0", "[eval.levels.bad].encoder_resolution"),
        ("delay = -2", "[eval.levels.bad].delay"),
        ("delay = 1.5", "[eval.levels.bad].delay"),
        ("velocity_filter = -180.0", "[eval.levels.bad].velocity_filter"),
        ("torque_noise = -1.0", "[eval.levels.bad].torque_noise"),
        ('effects = ["encoder"]', "[eval.levels.bad].effects"),
        ('base = "nosuch"', "[eval.levels.bad].base"),
        ('base = "bad"', "[eval.levels.bad].base"),
    ],
)
def test_bad_effect_settings_are_refused_when_the_preset_loads(
    tmp_path: Path, lines: str, key: str
) -> None:
    path = _preset_with(tmp_path, lines)
    with pytest.raises(PrioctlError) as err:
        load_preset(path)
    msg = str(err.value)
    assert key in msg, msg
    assert str(path) in msg and "\n" not in msg


def test_an_unknown_effect_lists_the_valid_ones(tmp_path: Path) -> None:
    with pytest.raises(PrioctlError, match=re.escape("velocity_filter")) as err:
        load_preset(_preset_with(tmp_path, 'effects = ["backlash"]'))
    assert "backlash" in str(err.value)


def test_a_level_takes_what_it_leaves_out_from_its_base(tmp_path: Path) -> None:
    pre = load_preset(_preset_with(tmp_path, 'base = "real"\ndelay = 4\ndescription = "four"'))
    bad, real = pre.evaluation.level("bad"), pre.evaluation.level("real")
    assert bad.delay == 4 and bad.description == "four"
    assert bad.encoder_resolution == real.encoder_resolution and bad.effects == real.effects
    assert bad.tilt == pre.evaluation.level("harsh").tilt


@pytest.mark.parametrize(("counts", "omega"), [(40000.0, 180.0), (None, 180.0), (4096.0, None)])
def test_the_compiled_sensor_is_the_numpy_reference_to_the_bit(
    counts: float | None, omega: float | None
) -> None:
    rng = np.random.default_rng(3)
    fast = JointSensor(7, 0.002, counts=None if counts is None else np.full(7, counts), omega=omega)
    ref = JointSensor(7, 0.002, counts=None if counts is None else np.full(7, counts), omega=omega)
    q = rng.uniform(-2, 2, 7)
    fast.reset(q)
    ref.reset(q)
    for _ in range(200):
        q = q + rng.normal(scale=0.01, size=7)
        qd = rng.normal(size=7)
        a, b = fast.update(q, qd), ref.update_reference(q, qd)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_a_level_based_on_real_can_switch_an_inherited_effect_off_by_its_size(
    tmp_path: Path,
) -> None:
    pre = load_preset(_preset_with(tmp_path, 'base = "real"\ndelay = 0\ntorque_noise = 0.0'))
    bad = pre.evaluation.level("bad")
    assert not bad.on("delay") and not bad.on("torque_noise") and bad.on("encoder")


def test_an_error_in_an_inherited_key_names_the_base_and_calm_is_a_base(tmp_path: Path) -> None:
    text = 'base = "worse"\n\n[eval.levels.worse]\ndelay = -1'
    with pytest.raises(PrioctlError, match=re.escape("[eval.levels.worse].delay")):
        load_preset(_preset_with(tmp_path, text))
    pre = load_preset(_preset_with(tmp_path, 'base = "calm"\ndelay = 2'))
    assert pre.evaluation.level("bad").delay == 2 and pre.evaluation.level("bad").tilt == 0.0
    with pytest.raises(PrioctlError, match=re.escape("[eval.levels.bad].base")):
        load_preset(
            _preset_with(
                tmp_path, 'base = "zz"\n\n[eval.levels.zz]\n'.replace("[eval.levels.zz]\n", "")
            )
        )
