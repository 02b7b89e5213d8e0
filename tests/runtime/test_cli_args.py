"""The command lines refuse a bad path or duration before anything runs, and say what nothing
answering means, naming the endpoint."""

from __future__ import annotations

import pytest

from dsam_companion.config.args import output_dir_arg
from dsam_companion.runtime import cli
from experiments import cli as sim_cli


def test_an_existing_file_is_no_output_directory(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for argv in (
        ["run", "hover_disturbed", "--out", str(f)],
        ["compare", "hover_disturbed", "--out", str(f)],
    ):
        with pytest.raises(SystemExit) as exc:
            sim_cli.main(argv)
        assert exc.value.code == 2 and "exists and is not a directory" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        cli.main(["fly", "--campaign", "sitl_eight", "--log-dir", str(f)])
    assert exc.value.code == 2 and "exists and is not a directory" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["fly", "--campaign", "sitl_eight", "--log-dir", str(f / "sub")])
    assert "is not a writable directory" in capsys.readouterr().err
    assert not (f.parent / "sub").exists()


def test_a_new_directory_under_a_writable_one_is_fine(tmp_path):
    assert output_dir_arg(str(tmp_path / "a" / "b")) == str(tmp_path / "a" / "b")
    assert output_dir_arg(str(tmp_path)) == str(tmp_path)


@pytest.mark.parametrize("bad", ["-1", "0", "nan", "inf", "soon"])
def test_durations_must_be_positive(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["arm", "--timeout", bad])
    assert exc.value.code == 2 and "seconds > 0" in capsys.readouterr().err


def test_nothing_answering_names_the_endpoint(tmp_path, capsys):
    from experiments.loopback import isolated_params

    client = isolated_params(tmp_path, "sitl_eight_short")[3]  # a free port: nobody answers there
    assert cli.main(["status", "--seconds", "0.3", "--link", client]) == 1
    err = capsys.readouterr().err
    assert "no heartbeat from the companion at udp 127.0.0.1:" in err and client in err
    assert cli.main(["arm", "--timeout", "0.3", "--link", client]) == 1
    out = capsys.readouterr()
    assert "refused" not in out.out and "no answer" in out.err and "udp 127.0.0.1:" in out.err
