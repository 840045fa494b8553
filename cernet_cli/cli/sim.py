"""`cernet sim serve --as reachy`: the simulator behind a real robot's own protocol."""

from __future__ import annotations

import enum
import time
from typing import Annotated, Optional

import typer

from cernet_cli.cli.common import JsonOpt, console, friendly_errors, ranged, stopped_exit, write_json

app = typer.Typer(
    help="Serve the simulator over a real robot's protocol, to rehearse a session without the robot.", no_args_is_help=True
)


class Robot(str, enum.Enum):
    reachy = "reachy"


class Physics(str, enum.Enum):
    kinematic = "kinematic"
    mujoco = "mujoco"


@app.command()
def serve(
    as_: Annotated[Robot, typer.Option("--as", help="Which robot to impersonate.")] = Robot.reachy,
    port: Annotated[
        int, typer.Option(help="TCP port (the Reachy SDK's default is 50055; 0 picks a free one).", min=0, max=65535)
    ] = 50055,
    host: Annotated[str, typer.Option(help="Address to listen on (keep 127.0.0.1 unless you mean to expose it).")] = "127.0.0.1",
    person: Annotated[
        str,
        typer.Option(
            help="What the simulated person draws when the arm is made compliant: "
            "'builtin', a dataset path, or 'none' (nobody moves the arm)."
        ),
    ] = "builtin",
    letters: Annotated[
        Optional[str],
        typer.Option(
            "--letters",
            "-l",
            help="Which letters of --person, in the order they are drawn "
            "(one per compliant period; default: all). A rehearsed `cernet record` asks for the letter it records instead.",
        ),
    ] = None,
    delay: Annotated[
        float,
        typer.Option(
            help="Seconds the person waits after the arm turns compliant (match `record --countdown`).", **ranged("seconds", True)
        ),
    ] = 3.0,
    variation: Annotated[
        str, typer.Option(help="How the person varies each demonstration: none|low|human|high or a gain.")
    ] = "human",
    seed: Annotated[int, typer.Option(help="Seed of the person's variations.")] = 0,
    right_arm: Annotated[bool, typer.Option("--right-arm", help="Also serve a right arm (the left one mirrored).")] = False,
    physics: Annotated[
        Physics,
        typer.Option(
            help="The arm behind the server: kinematic (the built-in simulator) or "
            "mujoco (the arm as a body: gravity, servo models, a table; "
            "needs cernet[mujoco])."
        ),
    ] = Physics.kinematic,
    duration: Annotated[
        Optional[float], typer.Option(help="Stop after this many seconds (default: until Ctrl-C).", **ranged("duration", True))
    ] = None,
    json_out: JsonOpt = None,
):
    """Serve the simulated Reachy 2021 left arm over the Reachy SDK's gRPC API, so the unmodified
    reachy-sdk (and `--backend reachy`) can drive it.  Ctrl-C stops it.

    Example: [bold]cernet sim serve --as reachy --port 50055 --letters abc --delay 3[/]
    (--physics mujoco: the arm as a body in MuJoCo, what the real arm's weight and servos do)
    then, in another shell: [bold]cernet record --backend reachy -o host=127.0.0.1 --letters abc --out data/rehearsal[/]
    """
    with friendly_errors():
        from cernet_cli.data.dataset import load_dataset
        from cernet_cli.robot.registry import discover

        trajs = None
        if person.lower() != "none":
            ds = load_dataset(person).first_per_class()
            if letters:
                ds = ds.select(list(letters))
                trajs = [ds.trajectories[ds.classes.index(c)] for c in letters]
            else:
                trajs = list(ds.trajectories)
        _check_address(host)
        if port:  # a port in use: one line, before anything starts
            from cernet_cli.viz.sinks import check_port_free

            check_port_free(host, port, "cernet sim serve --port")
        cls = discover()[as_.value].load()  # the class only: serving needs no connection to a robot
        extra = {} if physics == Physics.kinematic else {"physics": physics.value}
        srv = cls.simulation_server(host, port, trajs, variation=variation, seed=seed, delay=delay, right_arm=right_arm, **extra)
        t0, bound, stopped = time.monotonic(), port, False
        try:  # a stop from the moment it serves: the server stopped, the summary written, exit 130 / 143 / 129
            try:
                bound = srv.start()
            except (OSError, RuntimeError) as e:
                hint = "; is another server on that port?" if port else ""
                raise ValueError(f"cannot serve on {_shown(host)}:{port} ({e}){hint}") from None
            console.print(
                f"simulated Reachy ({as_.value}) on [bold]{_shown(host)}:{bound}[/] "
                f"- connect with: --backend reachy -o host={host} -o port={bound}   (Ctrl-C stops)"
            )
            t0 = time.monotonic()
            while duration is None or time.monotonic() - t0 < duration:
                time.sleep(0.2)
        except KeyboardInterrupt:  # Ctrl-C, SIGTERM, SIGHUP
            stopped = True
        finally:
            srv.stop()
        console.print(
            f"stopped after {time.monotonic() - t0:.1f} s; calls served: "
            + ", ".join(f"{k} {v}" for k, v in sorted(srv.counts.items()))
        )
        write_json(
            json_out,
            {
                "robot": as_.value,
                "physics": physics.value,
                "host": host,
                "port": bound,
                "seconds": time.monotonic() - t0,
                "calls": srv.counts,
                "demonstrations": 0 if srv.person is None else srv.person.count,
                "stopped_by": None if not stopped else signal_name(),
            },
        )
        if stopped:
            raise stopped_exit()


def _shown(host: str) -> str:
    """``host`` as it is written before a port: an IPv6 address in brackets ([::]:50055)."""
    return f"[{host.strip('[]')}]" if ":" in host else host


def signal_name() -> str:
    """What stopped the server: SIGINT (Ctrl-C), SIGTERM or SIGHUP."""
    import signal

    from cernet_cli.signals import received

    return signal.Signals(received() or signal.SIGINT).name


def _check_address(host: str) -> None:
    """An IPv6 address (``--host ::``) where this machine has no IPv6 is one plain line, before
    the gRPC server tries it (it would log its own error line first)."""
    import errno
    import ipaddress
    import socket

    try:
        v6 = ipaddress.ip_address(host.strip("[]")).version == 6
    except ValueError:
        return  # a host name: the server resolves it
    if not v6:
        return
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_STREAM) as s:
            s.bind((host.strip("[]"), 0))
    except OSError as e:
        if e.errno in (errno.EAFNOSUPPORT, errno.EADDRNOTAVAIL, errno.EPROTONOSUPPORT):
            raise ValueError(
                f"cannot serve on [{host.strip('[]')}]: IPv6 is not available on this machine ({e.strerror or e}); "
                "use --host 127.0.0.1 (this machine) or 0.0.0.0 (every IPv4 interface)"
            ) from None
        raise ValueError(f"cannot serve on [{host.strip('[]')}] ({e.strerror or e})") from None
