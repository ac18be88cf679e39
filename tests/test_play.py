"""mugen-play: a few frames to an mp4, reference-free generation, and its errors."""

import pytest
import torch
from evalkit import offscreen_gl_error, tiny_checkpoint

from runners.play import main as play_main


@pytest.fixture(scope="module")
def gl():
    err = offscreen_gl_error()
    if err:
        pytest.skip(f"offscreen OpenGL unavailable: {err}")


def test_play_records_an_mp4(root, gl, tmp_path, capsys):
    imageio = pytest.importorskip("imageio.v3")
    video = tmp_path / "play.mp4"
    assert play_main(["--checkpoint", str(tiny_checkpoint(root)), "--clip", "glide", "--frames", "5",
                      "--video", str(video)]) == 0
    frames = imageio.imread(video)
    assert frames.shape == (6, 480, 640, 3)  # the reset frame and 5 steps
    out = capsys.readouterr().out
    assert f"wrote {video}" in out and "codes" in out


def test_generate_walks_through_codes(root, gl, tmp_path, capsys):
    assert play_main(["--checkpoint", str(tiny_checkpoint(root)), "--generate", "--frames", "4",
                      "--video", str(tmp_path / "gen.mp4")]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if "codes" in x][0]
    assert "over 4 steps" in line


def test_generate_steers_to_a_command(root, gl, tmp_path, capsys, monkeypatch):
    from mugen_rl.checkpoints import LoadedPolicy, load_policy, root_velocity_command
    from mugen_rl.steering import DEFAULT_GAIN, DEFAULT_LOOKAHEAD

    calls = []
    steer = LoadedPolicy.steer
    monkeypatch.setattr(LoadedPolicy, "steer", lambda self, obs, body, target, *a, **kw: calls.append(
        (body.pos.shape, root_velocity_command(body)[0], target[0], kw)) or steer(self, obs, body, target, *a, **kw))
    ckpt = str(tiny_checkpoint(root))
    assert play_main(["--checkpoint", ckpt, "--generate", "--command", "0.5,0,-0.2",
                      "--frames", "3", "--video", str(tmp_path / "steer.mp4")]) == 0
    assert [shape for shape, *_ in calls] == [(1, 24, 3)] * 3  # every step, the sim's body states
    # `mugen_rl.steering.Steering`: the first target is c + g (c - recent), recent = c + dt (v - c) (horizon 1 s)
    c, (_, v, target, kw), dt = torch.tensor([0.5, 0.0, -0.2]), calls[0], load_policy(ckpt).env_config().control_dt
    torch.testing.assert_close(target, c - DEFAULT_GAIN * dt * (v - c))
    assert kw["lookahead"] == DEFAULT_LOOKAHEAD and kw["prev_codes"] is None and calls[1][3]["prev_codes"] is not None
    assert "over 3 steps" in capsys.readouterr().out


def test_play_errors(root, tmp_path, capsys, monkeypatch):
    def user_error(argv, match):
        assert play_main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mugen-play: error: ") and match in err[0], err

    user_error(["--checkpoint", str(tmp_path / "none.pt")], "checkpoint not found")
    user_error(["--checkpoint", str(tiny_checkpoint(root, "mlp", 0)), "--generate"], "needs a VQ checkpoint")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--clip", "moonwalk"], "no clip 'moonwalk'")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--command", "0.5,0,0"], "add --generate")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--prior-from", str(tiny_checkpoint(root))],
               "add --generate")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--generate", "--prior-from", str(tiny_checkpoint(root))],
               "not a fine-tuned MuGen student")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--generate", "--greedy", "--command", "0.5,0,0"],
               "exclude each other")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    user_error(["--checkpoint", str(tiny_checkpoint(root)), "--viewer"], "needs a display")
