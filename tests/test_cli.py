"""The ``mhtrack`` command line: help, version, and the argument forms (no server, no OpenCL)."""

import json
import shutil
import socket
from importlib import metadata
from pathlib import Path

import cv2
import pytest

import mhtrack
from mhtrack.apps import cli


def _flat(text: str) -> str:
    """``text`` with its line wrapping undone (help is wrapped to the terminal's width)."""
    return " ".join(text.split())


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def test_top_level_help_is_whole_and_lists_every_command_once(capsys):
    text = _help(capsys)
    flat = _flat(text)
    assert text.startswith("usage: mhtrack [-h] [--version] COMMAND [OPTIONS]")
    assert _flat(cli.DESCRIPTION) in flat  # the whole description, not its first line cut mid-sentence
    assert flat.count("mhtrack tracks people in 3D") == 1 and "options with their defaults." in flat
    listed = [line.split()[0] for line in text.split("\ncommands:\n")[1].splitlines()
              if line.startswith("    ")]
    assert listed == [name for _, name, _ in cli.COMMANDS] and listed[0] == "demo"
    assert sorted(listed) == sorted(cli.build_parser().commands)
    for _, name, summary in cli.COMMANDS:
        assert f"    {name}" in text and summary in text


# per command, a default its help must show
DEFAULTS = {"demo": "(default: 450)", "simulate": "(default: full)", "track": "(default: built-in)",
            "evaluate": "(default: 0.5)", "serve": "(default: [server] port, 7700)",
            "replay": "(default: RUN/run.json's, else 25)", "client": "(default: 7700)",
            "config": "(default: the built-in configuration)", "simulate-lighting": "(default: 376 240)",
            "train-light": "(default: 1500)", "flow": "(default: 1)", "experiment-fusion": "(default: 100)",
            "detect": "(default: all)"}


@pytest.mark.parametrize("name", [name for _, name, _ in cli.COMMANDS])
def test_every_command_has_a_description_and_shows_its_defaults(name, capsys):
    parser = cli.build_parser().commands[name]
    text = _help(capsys, name)
    flat = _flat(text)
    assert text.startswith(f"usage: mhtrack {name} [-h]")
    assert len(parser.description) > 150 and _flat(parser.description) in flat
    assert "default: None" not in flat and "default: False" not in flat and "default: ''" not in flat
    if name == "info":  # no options: nothing to default
        assert [a.dest for a in parser._actions] == ["help"]
    else:
        assert DEFAULTS[name] in flat
        assert flat.count("(default:") >= 2 or name == "config"


def test_writes_are_named_in_the_descriptions():
    commands = cli.build_parser().commands
    for name, what in {"track": ["RUN/tracks.csv", "RUN/events.jsonl", "RUN/top_view.png"],
                       "evaluate": ["OUT/metrics.json", "OUT/trajectories.png", "OUT/detection_metrics.json"],
                       "detect": ["OUT/detections.csv", "OUT/maps/NNNNNN.png"],
                       "simulate": ["DIR/gt.csv", "DIR/calibration/"], "demo": ["OUT/sim", "OUT/eval"],
                       "info": ["Writes nothing"], "replay": ["Writes nothing unless --record"]}.items():
        for w in what:
            assert w in _flat(commands[name].description), (name, w)


def test_version_is_the_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out == f"mhtrack {metadata.version('mhtrack')}\n"
    assert metadata.version("mhtrack") == mhtrack.__version__  # pyproject.toml takes it from there


def test_version_falls_back_to_the_source_tree(monkeypatch):
    def missing(name):
        raise metadata.PackageNotFoundError(name)
    monkeypatch.setattr(metadata, "version", missing)
    assert cli.version() == mhtrack.__version__


def test_no_command_prints_the_help_and_exits_2(capsys):
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: mhtrack") and "\ncommands:\n" in err


@pytest.mark.parametrize("argv", [
    ["client", "get_targets", "ids=[2]", "fields=x", "--port", "7", "--compact"],  # the forms of before
    ["client", "--port", "7", "--compact", "get_targets", "ids=[2]", "fields=x"],
    ["client", "get_targets", "--port", "7", "ids=[2]", "--compact", "fields=x"],  # options among them
    ["client", "--port=7", "get_targets", "ids=[2]", "--compact", "fields=x"],
])
def test_client_options_go_before_or_after_the_command(argv):
    args = cli.parse_args(argv)
    assert (args.cmd, args.args, args.port, args.compact, args.host) == \
        ("get_targets", ["ids=[2]", "fields=x"], 7, True, "127.0.0.1")


def test_client_still_refuses_unknown_options(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(["client", "ping", "verbose=1", "--verbose"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: mhtrack client") and "unrecognized arguments: --verbose" in err
    with pytest.raises(SystemExit):
        cli.parse_args(["track", "--input", "a", "--out", "b", "extra"])
    assert "mhtrack track: error: unrecognized arguments: extra" in capsys.readouterr().err


def test_client_with_options_after_the_command_reaches_the_network(capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    code = cli.main(["client", "get_targets", "--port", str(port), "ids=[2]", "--timeout", "2", "--compact"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("mhtrack client: connection: cannot connect to 127.0.0.1:")
    assert "usage" not in err


def test_replay_takes_its_run_positionally_or_as_input(capsys):
    assert cli.parse_args(["replay", "runs/a", "--loop"]).input == Path("runs/a")
    args = cli.parse_args(["replay", "--input", "runs/a", "--loop"])
    assert args.input == Path("runs/a") and args.loop and "_run" not in vars(args)
    assert cli.parse_args(["replay", "runs/a", "--input", "runs/a"]).input == Path("runs/a")
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(["replay", "runs/a", "--input", "runs/b"])
    assert exc.value.code == 2 and "RUN given twice" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(["replay", "--loop"])
    assert exc.value.code == 2 and "required: RUN (or --input RUN)" in capsys.readouterr().err


def test_one_style_with_the_old_forms_kept():
    assert cli.parse_args(["simulate", "s.toml", "--out", "o"]).scenario == Path("s.toml")
    assert cli.parse_args(["simulate", "--scenario", "s5_3_1_light_drop", "--out", "o"]).scenario == \
        Path("s5_3_1_light_drop")
    assert cli.parse_args(["simulate", "--random", "3", "--out", "o"]).scenario is None
    for flag in ("--input", "--data"):
        assert cli.parse_args(["train-light", flag, "imgs", "--out", "m.json"]).data == Path("imgs")
    for command in (["track", "--input", "a", "--out", "b"], ["demo"], ["simulate", "s.toml", "--out", "o"],
                    ["simulate-lighting", "--out", "o"], ["train-light", "--out", "m"],
                    ["experiment-fusion", "--out", "o"]):
        assert cli.parse_args([*command, "-q"]).quiet and cli.parse_args([*command, "--quiet"]).quiet
        assert not cli.parse_args(command).quiet


def test_a_folder_named_mhtrack_where_it_runs_does_not_hide_the_shipped_files(tmp_path):
    """Run from a folder that holds a directory ``mhtrack`` (which an editable install lets shadow
    the package as a namespace), the shipped lighting model, scenarios, dashboard files and
    kernels are still found."""
    import subprocess
    import sys
    (tmp_path / "mhtrack").mkdir()
    code = ("from mhtrack.robustness.lighting import LightingClassifier; LightingClassifier.load(None)\n"
            "from mhtrack.apps.demo import scenario_path; assert scenario_path('s5_2_1_four_targets').is_file()\n"
            "from mhtrack.server.http import _static_files; assert 'index.html' in _static_files()\n"
            "from mhtrack.device import kernels_dir; assert (kernels_dir() / 'pom.cl').is_file()\n")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.fixture(scope="module")
def one_frame_source(tmp_path_factory):
    """A simulated source of one frame set (four cameras)."""
    from mhtrack.simulator.scenario import from_dict
    from mhtrack.simulator.writer import simulate
    cams = [{"name": f"cam{i}", "resolution": [96, 64], "position": p, "look_at": [3.0, 3.0, 0.8], "hfov_deg": 80.0}
            for i, p in enumerate([[0.1, 0.1, 2.9], [5.9, 0.1, 2.9], [5.9, 5.9, 2.9], [0.1, 5.9, 2.9]])]
    sc = from_dict({"scenario": {"name": "one", "frames": 1, "fps": 25, "seed": 1},
                    "room": {"size": [6.0, 6.0, 3.0], "tracking_area": [0.5, 0.5, 5.5, 5.5]},
                    "camera": cams, "light": [{"position": [3.0, 3.0, 2.95], "schedule": [[0, 1.0]]}]})
    return simulate(sc, tmp_path_factory.mktemp("source") / "sim", progress=False)


@pytest.mark.render
@pytest.mark.parametrize("config, message", [
    ('[device]\nname = "no such device"\n', "no OpenCL device matches"),
    ('[lighting]\nmodel = "/nonexistent/model.json"\n', "cannot read the lighting model"),
    ('[lighting]\nbins = 17\n', "expects 32-bin histograms and lighting.bins is 17"),
    ('[areas]\ntracking_area = [0, 0, 1000, 1000]\ndetection_area = [1, 1, 9, 9]\n', "at most 100000 m²"),
    ('[tracker]\nmin_views = 5\n', "tracker.min_views is 5 and the input has 4 camera(s)"),
])
def test_start_up_errors_of_track_are_one_line(one_frame_source, tmp_path, capsys, config, message):
    path = tmp_path / "bad.toml"
    path.write_text(config)
    assert cli.main(["track", "--input", str(one_frame_source), "--config", str(path), "--out",
                     str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


ASCII_LOCALE = {"LC_ALL": "C", "LANG": "C", "PYTHONUTF8": "0", "PYTHONCOERCECLOCALE": "0"}  # no UTF-8 mode


@pytest.mark.render
def test_track_writes_its_config_as_utf8_whatever_the_locale(one_frame_source, tmp_path):
    """RUN/config.toml is TOML, so UTF-8, also where the locale's encoding is ASCII (or Latin-1)."""
    import os
    import subprocess
    import sys
    from mhtrack.config import load_config
    path = tmp_path / "site.toml"
    path.write_text('[[server.zone]]\nname = "Küche"\npolygon = [1.0, 1.0, 2.0, 1.0, 2.0, 2.0]\n', encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "mhtrack", "track", "--input", str(one_frame_source), "--config",
                           str(path), "--out", str(tmp_path / "run"), "-q"], capture_output=True, text=True,
                          env={**os.environ, **ASCII_LOCALE}, timeout=300)
    assert done.returncode == 0, done.stderr
    assert load_config(tmp_path / "run" / "config.toml").server.zone[0].name == "Küche"


def test_config_defaults_are_utf8_whatever_the_locale():
    """`mhtrack config --defaults > site.toml` gives the file that the loader reads (it holds a §)."""
    import os
    import subprocess
    import sys
    from conftest import REPO
    done = subprocess.run([sys.executable, "-m", "mhtrack", "config", "--defaults"], capture_output=True,
                          env={**os.environ, **ASCII_LOCALE}, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == (REPO / "configs" / "default.toml").read_bytes()


def test_the_token_comes_from_the_command_line_a_file_or_the_environment(tmp_path, monkeypatch):
    """--token or --token-file (not both), else MHTRACK_TOKEN, else none (a server's config then)."""
    secret = tmp_path / "token"
    secret.write_text("  from-file\n")  # as `echo` writes it, surrounding whitespace ignored
    monkeypatch.delenv("MHTRACK_TOKEN", raising=False)
    for command in (["replay", "run"], ["serve", "--input", "run"], ["client", "ping"]):
        def token(*extra):
            return cli.given_token(cli.parse_args([*command, *extra]))
        assert token() is None
        monkeypatch.setenv("MHTRACK_TOKEN", "from-env")
        assert token() == "from-env"
        assert token("--token-file", str(secret)) == "from-file"
        assert token("--token", "from-argv") == "from-argv"
        with pytest.raises(SystemExit) as exc:
            cli.parse_args([*command, "--token", "a", "--token-file", str(secret)])
        assert exc.value.code == 2
        monkeypatch.setenv("MHTRACK_TOKEN", "")
        assert token() is None
        monkeypatch.delenv("MHTRACK_TOKEN")


@pytest.mark.parametrize("content, message", [
    (None, "cannot read the token file (Is a directory)"),
    ("\n \n", "the token file is empty"),
    ("one\ntwo\n", "the token file must hold the token on one line"),
    (b"\xff\xfe", "the token file is not UTF-8 text (byte 0)"),
])
def test_a_bad_token_file_is_one_line_and_exit_2(tmp_path, capsys, content, message):
    path = tmp_path / "token"
    if content is None:
        path.mkdir()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    for argv in (["replay", str(tmp_path / "run")], ["serve", "--input", str(tmp_path / "run")],
                 ["client", "standby"]):
        assert cli.main([*argv, "--token-file", str(path)]) == 2
        err = capsys.readouterr().err
        assert err == f"mhtrack {argv[0]}: {path}: {message}\n"
    assert cli.main(["client", "standby", "--token-file", str(tmp_path / "missing")]) == 2
    assert "missing: cannot read the token file (No such file or directory)" in capsys.readouterr().err


def _closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens there now
    return port


@pytest.mark.parametrize("argv, message", [
    (["ping", "x=" + "9" * 5000], "argument 'x': integers must lie in [-2**63, 2**63 - 1]"),  # int()'s 4300 digits
    (["get_targets", "ids=[1, 9223372036854775808]"], "argument 'ids': integers must lie in"),
    (["9" * 5000], "command '999999999999...9999999999999': integers must lie in"),
    (["set_param", "key=tracker.gate", "value=1e999"], "argument 'value': numbers must lie within a float's range"),
    (["ping", "x=" + "[" * 100000], "argument 'x': nested too deeply"),
    (["ping", "a" * 100000], "argument 'aaaaaaaaaaaa...aaaaaaaaaaaaa' is not KEY=VALUE"),
    (["ping", "--host", "a" * 100000], "cannot connect: 'aaaaaaaaaaaa...aaaaaaaaaaaaa' is not a host name"),
    (["²"], "connection: cannot connect to 127.0.0.1:"),  # a digit to isdigit(), not to int(): a name
])
def test_hostile_client_arguments_are_one_short_line_and_exit_2(capsys, argv, message):
    assert cli.main(["client", *argv, "--port", str(_closed_port()), "--timeout", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mhtrack client: ") and message in err, err
    assert len(err.splitlines()) == 1 and len(err) < 200


@pytest.mark.parametrize("option, value, message", [
    ("--port", "99999", "expected a TCP port, 1-65535, got '99999'"),  # the resolver would take it as 34463
    ("--port", "9" * 5000, "expected a TCP port, 1-65535, got '999999999999...9999999999999'"),
    ("--timeout", "nan", "expected seconds, more than 0 and at most 86400, got 'nan'"),
    ("--timeout", "inf", "at most 86400, got 'inf'"),
    ("--timeout", "-1", "more than 0"),
    ("--timeout", "1e999", "got '1e999'"),
])
def test_client_options_out_of_range_are_usage_errors(capsys, option, value, message):
    with pytest.raises(SystemExit) as exc:
        cli.main(["client", "ping", option, value])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"argument {option}: expected" in err and message in err
    assert "Traceback" not in err


def test_client_values_are_json_else_strings_and_nan_is_a_string():
    assert cli._client_value("[1, 2.5, true]") == [1, 2.5, True]
    assert cli._client_value("9223372036854775807") == 2**63 - 1
    assert cli._client_value("fields") == "fields"
    assert [cli._client_value(t) for t in ("NaN", "Infinity", "-Infinity")] == ["NaN", "Infinity", "-Infinity"]


def _one_connection_server(handle) -> int:
    """A TCP server on 127.0.0.1 that passes its first connection to ``handle`` in a thread."""
    import threading
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)

    def serve():
        with listener:
            conn, _ = listener.accept()
            with conn:
                handle(conn)

    threading.Thread(target=serve, daemon=True).start()
    return listener.getsockname()[1]


def _reset(conn):
    import struct
    conn.recv(1)
    conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close with RST


@pytest.mark.parametrize("handle, code, message", [
    (lambda conn: conn.sendall(b"SSH-2.0-OpenSSH_9.6\r\n"), 2, "not an mhtrack target server: it answered 'SSH-2.0"),
    (lambda conn: conn.sendall(b'{"id": 1, "ok": true, "result": ' + b"9" * 5000 + b"}\n"), 2,
     "not an mhtrack target server"),
    (_reset, 2, "connection: the connection broke (Connection reset by peer)"),
])
def test_a_server_that_is_not_one_or_breaks_off_is_one_line(capsys, handle, code, message):
    port = _one_connection_server(handle)
    assert cli.main(["client", "ping", "--port", str(port), "--timeout", "5"]) == code
    err = capsys.readouterr().err
    assert err.startswith("mhtrack client: ") and message in err and len(err.splitlines()) == 1, err


def test_config_show_leaves_the_token_out(tmp_path, capsys):
    """--show prints the configuration in force, which people paste into issues: the token is
    blank, a comment says one is set, and the output still loads."""
    from mhtrack.config import load_config
    site = tmp_path / "site.toml"
    site.write_text('[server]\ntoken = "s3cret-t0ken"\nport = 7710\n')
    assert cli.main(["config", "--check", str(site), "--show"]) == 0
    out = capsys.readouterr().out
    assert "s3cret-t0ken" not in out and "# [server] token is set; left blank here (a secret)" in out
    shown = tmp_path / "shown.toml"
    shown.write_text(out.split("\n", 1)[1])  # after the line "FILE: valid"
    assert load_config(shown).server.token == "" and load_config(shown).server.port == 7710
    assert cli.main(["config", "--show"]) == 0
    assert "token is set" not in capsys.readouterr().out


@pytest.mark.render
def test_a_corrupt_jpeg_frame_is_a_camera_problem_event_and_tracking_goes_on(one_frame_source, tmp_path):
    source = tmp_path / "source"
    shutil.copytree(one_frame_source, source)
    png = source / "cam2" / "000000.png"
    data = bytearray(cv2.imencode(".jpg", cv2.imread(str(png)))[1].tobytes())
    middle = (data.find(b"\xff\xda") + len(data)) // 2
    data[middle:middle + 16] = bytes(b ^ 0xFF for b in data[middle:middle + 16])  # bits flipped mid-scan
    png.unlink()
    (source / "cam2" / "000000.jpg").write_bytes(bytes(data))
    assert cli.main(["track", "--input", str(source), "--out", str(tmp_path / "run"), "-q"]) == 0
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    problems = [e for e in events if e["type"] == "camera_problem"]
    assert len(problems) == 1 and problems[0]["frame"] == 0, events
    assert problems[0]["message"].startswith("camera cam2: 000000.jpg is damaged (decoder: Corrupt JPEG data")


@pytest.mark.render
@pytest.mark.parametrize("fx, t_scale, message", [
    (1e-9, 1.0, "camera cam1: its calibration (fx 1e-09, fy 1e-09, "),
    (None, 1e300, "cam1.yml: camera 'cam1': calibration values beyond ±3.4e38"),
])
def test_an_absurd_calibration_is_refused_at_start_in_one_line(one_frame_source, tmp_path, capsys, fx, t_scale,
                                                              message):
    from mhtrack.camera import load_calibration
    source = tmp_path / "source"
    shutil.copytree(one_frame_source, source)
    path = source / "calibration" / "cam1.yml"
    cam = load_calibration(path)
    K = cam.K.copy()
    if fx is not None:
        K[0, 0] = K[1, 1] = fx
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in (("image_width", cam.width), ("image_height", cam.height), ("camera_matrix", K),
                       ("R", cam.R), ("tvec", cam.t.reshape(3, 1) * t_scale)):
        fs.write(key, value)
    fs.release()
    assert cli.main(["track", "--input", str(source), "--out", str(tmp_path / "run"), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
