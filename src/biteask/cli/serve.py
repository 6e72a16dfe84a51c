"""The ``biteask serve`` command: the person's web page for live sessions (see :func:`register`).

``biteask serve --dir meals/`` serves every session of ``meals/`` (one SQLite
log each, resumed when the server starts) and opens a first one when none
is running; once it listens, it prints the person's URL and the researcher's
(a busy port: one line, exit 2, no URL). It binds 127.0.0.1; any other
``--host`` needs the printed token (``docs/web.md``); for ``0.0.0.0`` the URLs
name this machine's LAN addresses and 127.0.0.1, which a tablet can open.
``/`` leads to the meal.
Needs the ``[live]`` extra (FastAPI, uvicorn, Jinja2, sse-starlette).

Exit codes: 2 bad input; after Ctrl-C (SIGINT), 130; after SIGTERM, 0. Either
way every robot is stopped and every log closed first. The code is set from
the signal the server received (:class:`_SignalledServer`), not left to
uvicorn's re-raise of it through asyncio's own Ctrl-C handler.
"""

from __future__ import annotations

import importlib.util
import signal
import socket
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated

import typer
from rich.markup import escape

from biteask.cli.common import (
    AlphaOption,
    BackendOption,
    DishesOption,
    FoodsOption,
    MaxTimestepsOption,
    MemoryOption,
    ModulesOption,
    NBatchOption,
    ProfileOption,
    console,
    guard,
    run_alone,
)
from biteask.cli.live_options import (
    DishOption,
    EpsilonM1Option,
    EpsilonM2Option,
    GammaOption,
    ImagesOption,
    LiveOperatingOption,
    MemoryFileOption,
    ModuleRuleOption,
    OutcomeOption,
    QuestionBudgetOption,
    RobotOption,
    RuleM1Option,
    RuleM2Option,
    SeedOption,
    TargetSrOption,
    meal_sources,
    settings_of,
)
from biteask.errors import BiteaskInputError
from biteask.live.operating import plan_operating
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, build_rules, live_modules, live_scopes

if TYPE_CHECKING:
    import uvicorn

    from biteask.web.hub import HubSettings, SessionHub
    from biteask.web.security import Access

LIVE_PACKAGES = ("fastapi", "uvicorn", "jinja2", "sse_starlette", "multipart")


def _check_extra() -> None:
    missing = [name for name in LIVE_PACKAGES if importlib.util.find_spec(name) is None]
    if missing:
        raise BiteaskInputError(
            "biteask serve",
            f"needs the [live] extra (missing {', '.join(missing)}): pip install 'biteask[live]'",
        )


def _positive(value: float, option: str) -> float:
    if not value > 0:
        raise BiteaskInputError(option, f"must be more than 0 seconds, got {value}")
    return value


def _check_port(port: int) -> None:
    if not 0 < port < 65536:
        raise BiteaskInputError("--port", f"must be in 1-65535, got {port}")


DirOption = Annotated[
    Path, typer.Option("--dir", help="The sessions' folder: one SQLite log per session.")
]
HostOption = Annotated[
    str, typer.Option(help="The address to listen on; any but loopback needs the token.")
]
PortOption = Annotated[int, typer.Option(help="The port to listen on.")]
TokenOption = Annotated[
    str | None,
    typer.Option(help="The token other hosts must send (default: made once, kept in --dir)."),
]
NewOption = Annotated[
    bool, typer.Option("--new/--no-new", help="Open a session when none is running.")
]
HeartbeatOption = Annotated[
    float, typer.Option(help="Seconds without the page's heartbeat before the robot stops.")
]
MotionOption = Annotated[float, typer.Option(help="Seconds the simulated robot takes per attempt.")]


def serve(
    folder: DirOption = Path("biteask-sessions"),
    host: HostOption = "127.0.0.1",
    port: PortOption = 8000,
    token: TokenOption = None,
    new: NewOption = True,
    backend: BackendOption = "simulated",
    robot: RobotOption = "simulated",
    dish: DishOption = None,
    dishes: DishesOption = None,
    foods: FoodsOption = None,
    images: ImagesOption = None,
    rule_m1: RuleM1Option = "rule_2",
    rule_m2: RuleM2Option = "rule_2",
    rule: ModuleRuleOption = None,
    epsilon_m1: EpsilonM1Option = "0.4",
    epsilon_m2: EpsilonM2Option = "0.4",
    n_batch: NBatchOption = 10,
    max_timesteps: MaxTimestepsOption = 5,
    profile: ProfileOption = "mobility_limited",
    outcome: OutcomeOption = "robot",
    seed: SeedOption = 0,
    alpha: AlphaOption = "0.1",
    memory: MemoryOption = False,
    memory_file: MemoryFileOption = None,
    modules: ModulesOption = None,
    target_sr: TargetSrOption = None,
    operating: LiveOperatingOption = None,
    gamma: GammaOption = None,
    question_budget: QuestionBudgetOption = None,
    heartbeat_timeout: HeartbeatOption = 4.0,
    motion_seconds: MotionOption = 2.0,
) -> None:
    """Serve the person's web page (one question per screen, STOP during motion) for live meals."""
    options = dict(locals())
    guard(_check_extra)
    guard(lambda: _check_port(port))
    sources = meal_sources(
        backend=backend,
        robot=robot,
        foods=foods,
        dishes=dishes,
        dish=dish,
        images=images,
        modules=modules,
    )
    meal = guard(lambda: settings_of(options, live_scopes(sources)))
    settings = _hub_settings(meal, sources, heartbeat_timeout, motion_seconds)
    _open_and_listen(folder, host, port, token, new, settings)


def _hub_settings(
    meal: SessionSettings, sources: SessionSources, heartbeat_timeout: float, motion_seconds: float
) -> HubSettings:
    """The hub's settings: each new meal's, and the page's guard (bad input: exit 2)."""
    from biteask.web.hub import HubSettings

    return HubSettings(
        sources=sources,
        settings=meal,
        heartbeat_timeout=guard(lambda: _positive(heartbeat_timeout, "--heartbeat-timeout")),
        motion_seconds=max(motion_seconds, 0.0),
    )


def _open_and_listen(
    folder: Path, host: str, port: int, token: str | None, new: bool, settings: HubSettings
) -> None:
    """Open the folder's sessions (bad input: one line, exit 2), then serve them."""
    from biteask.web.hub import SessionHub
    from biteask.web.security import Access

    def prepare() -> Access:
        # A modules file a meal cannot run is refused now, not when the person starts a meal;
        # so is a rule (--rule MODULE=NAME) for a module the pipeline does not have.
        # So is a --target-sr scope it lacks, or a rule without a knob to steer.
        modules = live_modules(settings.sources)
        plan_operating(settings.settings, modules, build_rules(settings.settings, modules))
        if folder.exists() and not folder.is_dir():
            raise BiteaskInputError("--dir", f"{folder} is a file; the sessions need a folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            return Access.for_folder(folder, host, token)
        except OSError as exc:
            raise BiteaskInputError("--dir", f"{folder}: {exc.strerror or exc}") from None

    access = guard(prepare)
    hub = SessionHub(folder, settings)

    def open_sessions() -> None:
        hub.resume_all()
        if new and not hub.unfinished():
            hub.open_new()

    guard(open_sessions)
    _listen(hub, access, host, port)


def _listen(hub: SessionHub, access: Access, host: str, port: int) -> None:
    import uvicorn

    from biteask.cli.serve_net import bind, reachable_hosts, server_parts
    from biteask.web.app import create_app

    # Bound first: a busy port is one clear line, and no URL is printed that is not ours.
    sock = guard(lambda: bind(host, port))
    bases = [f"http://{name}:{port}" for name in reachable_hosts(host)]

    def ready(hub: SessionHub) -> None:
        query = "" if access.token is None else f"?token={access.token}"
        for sid in hub.sessions:
            for base in bases:
                console.print(
                    f"person's page:     {escape(base)}/s/{sid}{escape(query)}", soft_wrap=True
                )
            for base in bases:
                console.print(
                    f"researcher's view: {escape(base)}/s/{sid}/researcher{escape(query)}",
                    soft_wrap=True,
                )
        # The last line: the server listens once it is printed (scripts and tests wait for it).
        console.print(f"serving {escape(str(hub.folder))} on {escape(bases[0])}", soft_wrap=True)
        console.file.flush()

    app = create_app(hub, access, on_ready=ready)
    try:
        loop, http = server_parts()
        config = uvicorn.Config(
            app, host=host, port=port, log_level="warning", loop=loop, http=http
        )
        _run_until_signalled(config, sock)
    finally:
        sock.close()


#: Exit code after Ctrl-C (128 + SIGINT), as a shell reports it.
EXIT_INTERRUPTED = 130


def _run_until_signalled(config: uvicorn.Config, sock: socket.socket) -> None:
    """Serve until a signal; Ctrl-C (SIGINT) ends in exit 130, SIGTERM in 0.

    uvicorn passes a signal on by raising it again once it has shut down, and
    under asyncio that lands in asyncio's own Ctrl-C handler, which only turns
    it into KeyboardInterrupt by cancelling the main task: a loaded machine
    saw exit 0 after Ctrl-C. So the signals uvicorn received are remembered
    here, and the code follows from them.
    """
    import uvicorn

    received: list[int] = []

    class SignalledServer(uvicorn.Server):
        def handle_exit(self, sig: int, frame: FrameType | None) -> None:
            received.append(sig)
            super().handle_exit(sig, frame)

    try:
        SignalledServer(config).run(sockets=[sock])
    except KeyboardInterrupt:
        raise typer.Exit(code=EXIT_INTERRUPTED) from None
    if signal.SIGINT in received:
        raise typer.Exit(code=EXIT_INTERRUPTED)


def register(app: typer.Typer) -> None:
    """Add ``biteask serve`` to ``app``."""
    app.command(name="serve")(serve)


if __name__ == "__main__":  # pragma: no cover
    run_alone("serve", register)
