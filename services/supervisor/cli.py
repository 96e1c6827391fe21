"""``tmsbot up``: run the whole stack (or part of it) under the supervisor."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``up`` to the main ``tmsbot`` app."""

    @app.command()
    def up(
        stack: Annotated[
            Path | None, typer.Option("--stack", help="Launch spec (default deploy/stack.toml).")
        ] = None,
        only: Annotated[
            list[str] | None,
            typer.Option("--only", help="Start only this process and its dependencies (repeat)."),
        ] = None,
        duration: Annotated[
            float | None, typer.Option("--duration", help="Stop everything after S seconds.")
        ] = None,
        log_dir: Annotated[
            Path, typer.Option("--log-dir", help="Each process's output goes to DIR/NAME.log.")
        ] = Path("logs"),
        plain: Annotated[
            bool, typer.Option("--plain", help="Log lines even on a terminal (no table).")
        ] = False,
        log_level: Annotated[str, typer.Option(help="DEBUG, INFO, WARNING.")] = "WARNING",
        secured: Annotated[
            bool,
            typer.Option(
                "--secured/--open",
                help="Secured bus (the default): a user per process, passwords made at the "
                "first start and kept in the user's state folder, access control. --open: no "
                "passwords.",
            ),
        ] = True,
    ) -> None:
        """Start every stack process in its own process group; restart crashed ones with
        back-off; show live status; on Ctrl-C/SIGTERM stop them all (SIGTERM, then SIGKILL)."""
        import sys

        from tmsbot.services.service import configure_logging
        from tmsbot.services.supervisor.config import SupervisorSettings
        from tmsbot.services.supervisor.stack import StackError, load_stack
        from tmsbot.services.supervisor.supervise import Supervisor

        configure_logging(log_level)
        settings = SupervisorSettings()
        try:
            spec = load_stack(stack or settings.stack_file)
            if secured:
                secure_stack(spec)
            supervisor = Supervisor(
                spec,
                only=only or None,
                log_dir=log_dir,
                tty=False if plain else None,
                status_period_s=settings.status_period_s,
                heartbeat_timeout_s=settings.heartbeat_timeout_s,
                rss_target_bytes=settings.rss_target_bytes,
            )
        except (StackError, ValueError) as error:
            typer.echo(str(error), err=True)
            raise typer.Exit(2) from None
        code = supervisor.run(duration)
        sys.stdout.flush()
        raise typer.Exit(code)


def router_port(stack) -> int | None:
    """The port of the stack's plain (not yet secured) router on this machine, or None."""
    for spec in stack.process:
        if spec.name == "router" and "-c" not in spec.command and spec.ready_tcp:
            return int(spec.ready_tcp.rsplit(":", 1)[1])
    return None


def secure_stack(stack) -> None:
    """Put ``stack`` on the secured bus (services/security/lab.py), its configs in the user's
    state folder (``<state>/up/zenoh``); a stack whose router is configured already (``-c``)
    or that has none is left as it is."""
    from tmsbot.services.security.lab import secure_demo_stack, state_dir

    port = router_port(stack)
    if port is None:
        return
    secure_demo_stack(stack, state_dir() / "up", port)
    typer.echo(
        f"secured bus: a user per process, passwords in {state_dir() / 'secrets'} (--open: none)",
        err=True,
    )


def make_app() -> typer.Typer:
    """A typer app with only ``up`` (tests, and ``python -m tmsbot.services.supervisor.cli``)."""
    app = typer.Typer(add_completion=False)
    register(app)

    @app.callback()
    def _root() -> None:
        """tmsbot supervisor."""

    return app


if __name__ == "__main__":
    make_app()()
