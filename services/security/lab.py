"""Rolling the secured bus out: passwords, per-user env files, configs with a lab's paths, and
the secured stack of ``tmsbot demo`` and ``tmsbot up`` (every process a client of the secured
router, each with its user).

The passwords are made at the first secured start and kept outside the repository, in this
user's state folder (:func:`state_dir`: ``$TMSBOT_STATE_DIR``, else
``$XDG_STATE_HOME/tmsbot``, else ``~/.local/state/tmsbot``; folder mode 700, files 600), so a
fresh clone runs secured with no set-up and an external tool finds the observer's password in
``<state>/secrets/observer.env``.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from tmsbot.services.security.acl import Layout, client_config, router_config
from tmsbot.services.security.policy import USERS, user

#: The lab hosts of a one-machine TLS bus, as the policy names them (all on this machine).
ONE_MACHINE_HOSTS = ("robot-pc", "camera-pc")
#: The host whose certificate the stack-wide client config presents (the supervisor's, the
#: operator's): the robot PC's.
STACK_HOST = "robot-pc"

#: Stack process name -> bus user (``tmsbot run <service>`` logs in as that service).
PROCESS_USERS = {u.name: u.name for u in USERS}


def new_passwords() -> dict[str, str]:
    """A fresh random password for every user (128 bits, URL-safe: no ``:`` to break the
    dictionary's ``user:password`` lines)."""
    return {u.name: secrets.token_urlsafe(16) for u in USERS}


def _private(path: Path, text: str) -> Path:
    path.touch(mode=0o600, exist_ok=True)
    path.chmod(0o600)
    path.write_text(text)
    return path


def write_secrets(out: Path, passwords: dict[str, str]) -> list[Path]:
    """``out/users.txt`` (the router's dictionary) and ``out/<user>.env`` (each service's
    ``TMSBOT_BUS_USER`` / ``TMSBOT_BUS_PASSWORD``, a systemd EnvironmentFile), all mode 600."""
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    written = [_private(out / "users.txt", "".join(f"{n}:{p}\n" for n, p in passwords.items()))]
    for name, password in passwords.items():
        text = f"TMSBOT_BUS_USER={name}\nTMSBOT_BUS_PASSWORD={password}\n"
        written.append(_private(out / f"{name}.env", text))
    return written


def read_passwords(users_file: Path) -> dict[str, str]:
    lines = users_file.read_text().splitlines()
    return dict(line.split(":", 1) for line in lines if line.strip())


#: The prefix of the committed example passwords (deploy/zenoh/secured/users.txt).
EXAMPLE_PASSWORD_PREFIX = "change-me"
#: Set to 1 to let a router start on the example passwords anyway (tests of those files).
ALLOW_EXAMPLE_ENV = "TMSBOT_ALLOW_EXAMPLE_PASSWORDS"


def state_dir() -> Path:
    """This user's tmsbot state folder (see the module's docstring); not created here."""
    if os.environ.get("TMSBOT_STATE_DIR"):
        return Path(os.environ["TMSBOT_STATE_DIR"])
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "tmsbot"


def lab_passwords(folder: Path | None = None) -> tuple[dict[str, str], Path]:
    """The passwords kept in ``folder`` (default ``<state_dir>/secrets``), made now (and
    written, :func:`write_secrets`) when there are none yet or a user is missing; returns
    them and the router's dictionary file."""
    import fcntl

    folder = (folder or state_dir() / "secrets").resolve()
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    users_file = folder / "users.txt"
    wanted = {u.name for u in USERS}
    # Two first starts at once (two demos) must not each write passwords of their own.
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        kept = read_passwords(users_file) if users_file.exists() else {}
        if set(kept) >= wanted and not example_passwords(kept):
            return kept, users_file
        passwords = {**new_passwords(), **{n: p for n, p in kept.items() if n in wanted}}
        if example_passwords(passwords):
            passwords = new_passwords()
        write_secrets(folder, passwords)
    return passwords, users_file


def lab_certificates(folder: Path | None = None) -> Path:
    """The lab CA and a certificate for each of :data:`ONE_MACHINE_HOSTS` in ``folder``
    (default ``<state_dir>/certs``, mode 700; keys 600), made now when any is missing
    (:mod:`~tmsbot.services.security.certs`, the ``openssl`` command), else kept. Returns
    the folder."""
    import fcntl

    from tmsbot.services.security.certs import Host, make_lab

    folder = (folder or state_dir() / "certs").resolve()
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        files = ["ca.pem", *(f"{h}.{ext}" for h in ONE_MACHINE_HOSTS for ext in ("pem", "key"))]
        if not all((folder / name).exists() for name in files):
            # The host certificates name 127.0.0.1 (and localhost) whatever the IP given.
            make_lab(folder, [Host(h, "127.0.0.1") for h in ONE_MACHINE_HOSTS])
    return folder


def example_passwords(passwords: dict[str, str]) -> list[str]:
    """The users whose password is one of the committed examples (``change-me-*``)."""
    return sorted(n for n, p in passwords.items() if p.startswith(EXAMPLE_PASSWORD_PREFIX))


def refuse_example_passwords(conf_json: str | None) -> str | None:
    """Why a router with this ``transport/auth/usrpwd`` section (zenoh's JSON of it) must not
    start: its dictionary holds an example password; None when it may (no dictionary, fresh
    passwords, or ``TMSBOT_ALLOW_EXAMPLE_PASSWORDS=1`` in a test)."""
    if os.environ.get(ALLOW_EXAMPLE_ENV) == "1" or not conf_json:
        return None
    usrpwd = json.loads(conf_json) or {}
    path = usrpwd.get("dictionary_file") if isinstance(usrpwd, dict) else None
    if not path or not Path(path).exists():
        return None
    users = example_passwords(read_passwords(Path(path)))
    if not users:
        return None
    return (
        f"{path} holds the example passwords ({', '.join(users[:3])}"
        f"{', ...' if len(users) > 3 else ''}): make fresh ones (tmsbot acl passwords --out DIR, "
        f"then point the router's dictionary_file there); {ALLOW_EXAMPLE_ENV}=1 only in tests"
    )


def write_json5(path: Path, config: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(config, indent=2) + "\n")
    return path


def secure_demo_stack(
    stack, out: Path, port: int, secrets_dir: Path | None = None, certs_dir: Path | None = None
) -> dict[str, object]:
    """Put ``stack`` (the demo's, or ``tmsbot up``'s) on a secured router: the passwords of
    :func:`lab_passwords` (``secrets_dir``, default the user's state folder: made at the
    first start, then kept), the router config in ``out/zenoh``, every process a client with
    its own user. With the stack's ``tls`` the router listens on TLS (mutual, loopback) with
    the certificates of :func:`lab_certificates` (``certs_dir``, default the state folder's),
    and every process presents its user's host's certificate (``out/zenoh/client-<host>.json5``).

    Returns the bus settings overrides of the demo's own session (the operator's).
    """
    out = out.resolve()
    passwords, users_file = lab_passwords(secrets_dir)
    tls = bool(stack.stack.tls)
    if tls:
        layout = Layout(
            router_address="127.0.0.1",
            port=port,
            users_file=str(users_file),
            certs_dir=str(lab_certificates(certs_dir)),
            router_host=STACK_HOST,
        )
        endpoint = f"tls/127.0.0.1:{port}"
    else:
        layout = Layout(port=port, users_file=str(users_file))
        endpoint = f"tcp/127.0.0.1:{port}"
    router = router_config(layout, tls=tls)
    router["listen"] = {"endpoints": [endpoint]}  # loopback only, on one machine
    config = write_json5(out / "zenoh" / "router.json5", router)
    # The client config waits for the router (the supervisor's monitor and the demo's own
    # session open while it is still starting) and logs in as the supervisor: the supervisor's
    # monitor reads only the stack-wide env, and a key given both stack-wide and per process
    # is an error of the supervisor, so each process's own user comes on top, from its env.
    host_files: dict[str, Path] = {}
    for host in ONE_MACHINE_HOSTS if tls else ():
        # Without a password: each process's own user comes from its env.
        host_files[host] = write_json5(
            out / "zenoh" / f"client-{host}.json5", client_config(layout, host)
        )
    client = client_config(layout, STACK_HOST if tls else None)
    client.setdefault("transport", {})["auth"] = {
        "usrpwd": {"user": "supervisor", "password": passwords["supervisor"]}
    }
    client_file = write_json5(out / "zenoh" / "client.json5", client)
    client_file.chmod(0o600)
    stack.stack.env |= {
        "TMSBOT_BUS_MODE": "client",
        "TMSBOT_BUS_LISTEN": "[]",
        "TMSBOT_BUS_CONNECT": json.dumps([endpoint]),
        "TMSBOT_BUS_CONFIG_FILE": str(client_file),
    }
    for spec in stack.process:
        if spec.name == "router":
            spec.command = ["tmsbot", "router", "-c", str(config), "-l", endpoint]
            continue
        if len(spec.services()) > 1:
            raise ValueError(
                f"stack process {spec.name!r} runs several services in one session, which "
                "the secured bus cannot tell apart (one user a process): run it --open"
            )
        name = PROCESS_USERS.get(spec.heartbeat or spec.name)
        if name is None:
            raise ValueError(f"stack process {spec.name!r} has no bus user (services/security)")
        spec.env |= {"TMSBOT_BUS_USER": name, "TMSBOT_BUS_PASSWORD": passwords[name]}
        host = user(name).hosts[0]
        if tls and host != STACK_HOST:
            # The one key a process overrides: its host's certificate, not the robot PC's.
            spec.env["TMSBOT_BUS_CONFIG_FILE"] = str(host_files[host])
    operator = user("operator").name
    return {
        "mode": "client",
        "listen": [],
        "connect": [endpoint],
        "config_file": client_file,
        "user": operator,
        "password": passwords[operator],
    }
