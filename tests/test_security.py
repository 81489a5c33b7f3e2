"""What a local run exposes to the network: every TCP socket its processes (the driver, Ray's GCS, raylet,
workers and agents, the metrics servers) listen on is a loopback one.

Sockets are read from /proc (net/tcp, net/tcp6 and each process's fds); only the processes of the test's own
Ray cluster (descendants of this pytest process) are inspected, never another cluster on the machine."""
import ipaddress
import os
from pathlib import Path

from learner.app.config import preset_config

LISTEN = "0A"  # the TCP state column of /proc/net/tcp


def _listening_sockets() -> dict[int, tuple[ipaddress._BaseAddress, int]]:
    """inode -> (address, port) of every listening TCP socket of this network namespace."""
    found = {}
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != LISTEN:
                continue
            hex_ip, hex_port = fields[1].split(":")
            raw = bytes.fromhex(hex_ip)  # 32-bit words in host (little-endian) order
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found[int(fields[9])] = (ipaddress.ip_address(raw), int(hex_port, 16))
    return found


def _descendants(pid: int) -> list[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def _sockets_of(pids: list[int]) -> list[tuple[int, str, ipaddress._BaseAddress, int]]:
    """(pid, program, address, port) of each listening socket the processes hold."""
    sockets = _listening_sockets()
    held = []
    for pid in pids:
        try:
            program = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:  # the process ended meanwhile
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:[") and int(target[8:-1]) in sockets:
                held.append((pid, Path(program).name, *sockets[int(target[8:-1])]))
    return held


def _is_loopback(address) -> bool:
    mapped = getattr(address, "ipv4_mapped", None)  # ::ffff:127.0.0.1
    return address.is_loopback or (mapped is not None and mapped.is_loopback)


def test_the_address_parser_reads_what_this_process_listens_on():
    import socket

    with socket.socket() as lo, socket.socket() as wildcard:
        lo.bind(("127.0.0.1", 0))
        wildcard.bind(("0.0.0.0", 0))
        lo.listen()
        wildcard.listen()
        mine = {(str(a), p) for _, _, a, p in _sockets_of([os.getpid()])}
        assert ("127.0.0.1", lo.getsockname()[1]) in mine and ("0.0.0.0", wildcard.getsockname()[1]) in mine
    assert not _is_loopback(ipaddress.ip_address("0.0.0.0")) and not _is_loopback(ipaddress.ip_address("::"))
    assert _is_loopback(ipaddress.ip_address("::ffff:127.0.0.1"))


def test_a_local_run_listens_on_loopback_only(ray_local, tmp_path):
    """A Trainer on the local Ray (actors, balancer, both metrics servers up): nothing beyond loopback."""
    import ray

    from learner.app.trainer import Trainer

    config = preset_config("default", iterations=1, envs_per_actor=4, horizon=8, out=str(tmp_path / "run"),
                           metrics_port=0)
    trainer = Trainer(config, tmp_path / "run", quiet=True)
    try:
        trainer.train()  # the actors' workers have run a batch and hold their servers
        assert {n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]} == {"127.0.0.1"}
        held = _sockets_of([os.getpid()] + _descendants(os.getpid()))
    finally:
        trainer.close()
    programs = {program for _, program, _, _ in held}
    # Ray's own processes, a rollout worker and the balancer were among those inspected
    assert {"gcs_server", "raylet", "ray::RolloutWorker", "ray::BalancerService"} <= programs, programs
    exposed = [h for h in held if not _is_loopback(h[2])]
    assert not exposed, "listening beyond loopback: " + ", ".join(f"{p} ({pid}) {a}:{port}"
                                                                  for pid, p, a, port in exposed)
