"""The package's public face and its command line."""

import drod
from drod.cli import main


def test_public_names_resolve():
    for name in drod.__all__:
        assert getattr(drod, name) is not None


def test_unknown_attribute_is_an_attribute_error():
    try:
        drod.no_such_thing  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("expected AttributeError")


def test_cli_without_command_prints_help(capsys):
    assert main([]) == 2
    assert "continue" in capsys.readouterr().out


def test_cli_unknown_option_is_one_line(capsys):
    try:
        main(["relax", "--bogus"])
    except SystemExit as exc:
        assert exc.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: error:") and "\n" not in err
