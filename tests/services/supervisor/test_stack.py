"""Stack file parsing and validation (services/supervisor/stack.py)."""

from __future__ import annotations

import pytest

from tmsbot.services.service import SERVICES
from tmsbot.services.supervisor.config import default_stack_file
from tmsbot.services.supervisor.stack import RestartPolicy, StackError, load_stack, parse_stack

MINIMAL = """
[[process]]
name = "a"
command = "tmsbot run ik-solver --set model=ur5"
"""


#: Services the default stack does not run: the UR controller emulator stands in for a real
#: controller only when a demo asks for it (``tmsbot demo --robot ur-emulator``); the navigator
#: needs a plan (``tmsbot demo --mri``); the phantom's joint logger a phantom robot
#: (``make demo-phantom``).
ON_DEMAND = {"ur-emulator", "navigator", "phantom"}


def test_default_stack_lists_every_service_after_the_router():
    stack = load_stack(default_stack_file())
    names = [p.name for p in stack.start_order()]
    assert names[0] == "router"
    assert set(names[1:]) == set(SERVICES) - ON_DEMAND
    assert all("router" in p.depends_on for p in stack.process if p.name != "router")
    heartbeats = {p.name: p.heartbeat for p in stack.process}
    assert heartbeats["router"] is None
    assert heartbeats["ik-solver"] == "ik-solver"


def test_composed_stack_runs_the_same_services_with_the_chain_in_one_process():
    composed = load_stack(default_stack_file().with_name("stack_composed.toml"))
    services = [name for p in composed.start_order() for name in p.services()]
    assert sorted(services) == sorted(set(SERVICES) - ON_DEMAND)
    chain = composed.by_name()["chain"]
    assert chain.services() == ["head-tracker", "motion-compensator", "ik-solver"]
    assert chain.heartbeat == "head-tracker"
    assert "chain" in composed.by_name()["robot-driver"].depends_on


def test_command_string_is_split_and_tmsbot_runs_this_interpreter():
    import sys

    proc = parse_stack(MINIMAL).process[0]
    assert proc.command == ["tmsbot", "run", "ik-solver", "--set", "model=ur5"]
    assert proc.argv()[:3] == [sys.executable, "-m", "tmsbot.services.cli"]
    assert proc.heartbeat == "ik-solver"


def test_restart_defaults_apply_unless_a_process_gives_its_own():
    stack = parse_stack(
        """
[restart]
policy = "always"
max_restarts = 2
[[process]]
name = "a"
command = ["sleep", "1"]
[[process]]
name = "b"
command = ["sleep", "1"]
restart = { policy = "never" }
"""
    )
    a, b = stack.process
    assert (a.restart.policy, a.restart.max_restarts) == ("always", 2)
    assert b.restart.policy == "never"


def test_backoff_doubles_up_to_its_maximum():
    policy = RestartPolicy(backoff_initial_s=0.5, backoff_max_s=3.0)
    assert [policy.delay_s(n) for n in range(1, 6)] == [0.5, 1.0, 2.0, 3.0, 3.0]


def test_dependencies_start_first_and_only_pulls_them_in():
    stack = parse_stack(
        """
[[process]]
name = "c"
command = "sleep 1"
depends_on = ["b"]
[[process]]
name = "a"
command = "sleep 1"
[[process]]
name = "b"
command = "sleep 1"
depends_on = ["a"]
[[process]]
name = "d"
command = "sleep 1"
"""
    )
    assert [p.name for p in stack.start_order()] == ["a", "b", "c", "d"]
    assert [p.name for p in stack.start_order(["c"])] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="unknown process"):
        stack.start_order(["zz"])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("[[process]]\nname = 'a'\ncommand = []\n", "process 'a': command: command must not be"),
        ("[[process]]\nname = 'A b'\ncommand = 'x'\n", r"process 'A b': name: name must match"),
        (
            "[[process]]\nname = 'a'\ncommand = 'x'\nrestart = { policy = 'sometimes' }\n",
            "process 'a': restart.policy: Input should be 'always', 'on-failure' or 'never'",
        ),
        (
            "[[process]]\nname = 'a'\ncommand = 'x'\n"
            "restart = { backoff_initial_s = 5, backoff_max_s = 1 }\n",
            r"process 'a': restart: backoff_max_s \(1.0\) must be >= backoff_initial_s",
        ),
        ("[[process]]\nname = 'a'\ncommand = 'x'\ncolour = 'red'\n", "process 'a': colour: Extra"),
        (
            "[[process]]\nname = 'a'\ncommand = 'x'\nready_tcp = 'localhost'\n",
            "process 'a': ready_tcp: ready_tcp must be host:port",
        ),
        ("[[process]]\ncommand = 'x'\n", r"process #1: name: Field required"),
        ("[[process]]\nname = 'a'\ncommand = 'x'\ndepends_on = ['b']\n", "depends on unknown 'b'"),
        (
            "[[process]]\nname = 'a'\ncommand = 'x'\n[[process]]\nname = 'a'\ncommand = 'y'\n",
            "process 'a' is defined twice",
        ),
        (
            "[[process]]\nname = 'a'\ncommand = 'x'\ndepends_on = ['b']\n"
            "[[process]]\nname = 'b'\ncommand = 'y'\ndepends_on = ['a']\n",
            "dependency cycle: a -> b -> a",
        ),
        ("[stack]\nrig = 'bench'\n", "process: Field required"),
        ("[[process]\nname = 'a'\n", "not valid TOML"),
    ],
)
def test_invalid_stacks_name_the_bad_entry(text: str, match: str):
    with pytest.raises(StackError, match=match):
        parse_stack(text, "bad.toml")


def test_missing_file_is_a_stack_error(tmp_path):
    with pytest.raises(StackError, match="cannot read stack file"):
        load_stack(tmp_path / "nope.toml")
