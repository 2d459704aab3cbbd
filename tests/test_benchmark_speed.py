"""`python -m benchmark.speed`: the one entry point of the speed suites names each script and
runs it with the options given after the suite's name."""

import os
import subprocess
import sys

from benchmark import speed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_every_suite_names_a_script_or_module_of_the_folder():
    for name, (entry, about) in speed.SUITES.items():
        if len(entry) == 1:
            assert os.path.isfile(os.path.join(ROOT, entry[0])), name
        else:
            assert entry[0] == "-m" and os.path.isfile(os.path.join(ROOT, *entry[1].split(".")) + ".py"), name
        assert about and name in speed.usage()


def test_an_unknown_suite_is_one_line(capsys):
    assert speed.main(["nope"]) == 2
    assert capsys.readouterr().err == f"Error: no suite 'nope'; the suites: {', '.join(speed.SUITES)}\n"


def test_a_suite_runs_its_script_with_the_options_from_another_folder(tmp_path):
    # threads.py imports no torch before its options are read: a cheap --help
    process = subprocess.run([sys.executable, "-m", "benchmark.speed", "threads", "--help"], cwd=tmp_path,
                             env=dict(os.environ, PYTHONPATH=ROOT), capture_output=True, text=True, timeout=120)
    assert process.returncode == 0, process.stderr
    assert process.stdout.startswith("usage: ") and "--rounds" in process.stdout
