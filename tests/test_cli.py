"""The command line: `info` output, and clear one-line errors instead of tracebacks."""

from __future__ import annotations

from guider_viz.cli import main

from conftest import real_data, write_small_recording


def test_info_lists_topics_roles_and_rates(tmp_path, capsys):
    write_small_recording(tmp_path / "bag", n=5)
    assert main(["info", str(tmp_path / "bag")]) == 0
    out = capsys.readouterr().out
    assert "/camera/camera/color/image_raw" in out and "sensor_msgs/msg/Image" in out
    assert "replay:   ready" in out
    assert "triggers: 0.3 s (Joy button 0)" in out
    line = next(row for row in out.splitlines() if row.strip().startswith("/joint_states"))
    assert line.split()[2:5] == ["5", "10.00", "joint_states"]


def test_info_on_a_folder_reports_each_recording_and_broken_ones(tmp_path, capsys):
    write_small_recording(tmp_path / "good", n=2)
    (tmp_path / "broken.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 7)
    assert main(["info", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "recording: " + str(tmp_path / "good") in out
    assert "broken.mcap" in out and "error:" in out


def test_errors_are_one_line_with_exit_code_2(tmp_path, capsys):
    assert main(["info", str(tmp_path / "missing.mcap")]) == 2
    err = capsys.readouterr()
    assert "no such file" in err.out + err.err and "Traceback" not in err.out + err.err
    bad_config = tmp_path / "bad.toml"
    bad_config.write_text("[topics]\nnot_a_role = '/x'\n")
    write_small_recording(tmp_path / "bag", n=1)
    assert main(["info", str(tmp_path / "bag"), "--config", str(bad_config)]) == 2
    assert "unknown topic roles" in capsys.readouterr().err


def test_an_output_path_that_cannot_be_written_is_one_line_naming_it(tmp_path, capsys):
    (tmp_path / "a_file").write_text("not a folder")
    out = tmp_path / "a_file" / "goalsets"  # under a file: no folder can be made there (whoever runs it)
    assert main(["simulate-goals", str(out), "--trials", "1", "--style", "fast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("guider-viz: error: ") and str(tmp_path / "a_file") in err and "Traceback" not in err
    write_small_recording(tmp_path / "bag", n=2)
    assert main(["evaluate", str(tmp_path / "bag"), "--out", str(tmp_path / "a_file")]) == 2  # before evaluating
    assert "is a file; give a folder" in capsys.readouterr().err


def test_info_on_real_talker_recordings(capsys):
    folder = real_data("rosbag2_talker")
    assert main(["info", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "std_msgs/msg/String" in out and "missing no colour image topic" in out
    assert "talker.db3" in out and "error:" not in out
