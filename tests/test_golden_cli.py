"""`python -m taipan.golden`'s command line: --help regenerates nothing, --controller only that law's logs.
The regeneration itself (real processes, replay before replacing) runs in tests/test_replay.py's checks of the
logs it wrote; here only which logs a command line selects."""
import pytest

from taipan import golden


@pytest.fixture
def calls(monkeypatch):
    seen = []
    monkeypatch.setattr(golden, "regenerate", lambda **kw: seen.append(kw) or 0)
    return seen


def test_help_regenerates_nothing(calls, capsys):
    with pytest.raises(SystemExit) as done:
        golden.main(["--help"])
    assert done.value.code == 0 and calls == [] and "--controller" in capsys.readouterr().out


def test_one_law_regenerates_its_logs_alone(calls):
    assert golden.main(["--controller", "supertwisting_i"]) == 0
    assert calls == [{"controllers": (), "realtime": False, "realistic_controllers": ("supertwisting_i",)}]


def test_smc_includes_the_real_time_log_and_no_argument_means_all(calls):
    golden.main(["--controller", "smc"])
    golden.main([])
    assert calls == [{"controllers": ("smc",), "realtime": True, "realistic_controllers": ()}, {}]


def test_an_unknown_law_is_refused(calls):
    with pytest.raises(SystemExit) as done:
        golden.main(["--controller", "bogus"])
    assert done.value.code == 2 and calls == []
