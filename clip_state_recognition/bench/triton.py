"""Benchmark: N robots on one Triton encoder server against N local encoders, same run.

For N = 1, 2 and 4 client processes each embeds a 640x480 photo-like frame after the other for
a fixed time, as a node does with its newest frame: once through one ``clip-state serve``
(dynamic batching, on this machine), once with its own local torch encoder. Reported: frames
per second per client and in total, latency median / p95, and the server's mean batch size
(Triton's ``nv_inference_count / nv_inference_exec_count`` over the run, from its metrics
endpoint).

The server runs under ``.venv-triton`` (``make triton-venv``); without it the section says so.
Run alone: ``python -m clip_state_recognition.bench triton --out /tmp/triton.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
CLIENT_COUNTS = (1, 2, 4)
MODELS = {
    "fixture": ("fixture model (64 px, 64-d)",
                ["--model", "fixture-clip", "--model-config",
                 str(REPO_ROOT / "clip_state_recognition" / "models" / "fixture_clip")]),
    "vit-b-32": ("ViT-B-32, random weights (224 px, 512-d)",
                 ["--model", "ViT-B-32", "--pretrained", "none"]),
}


def _spec_from_args(model_args: list[str]) -> Any:
    """The :class:`ModelSpec` that one of :data:`MODELS`' option lists names."""
    from clip_state_recognition.core.model_spec import ModelSpec

    options = dict(zip(model_args[::2], model_args[1::2]))
    return ModelSpec.from_options(name=options.get("--model"),
                                  pretrained=options.get("--pretrained"),
                                  config=options.get("--model-config"))


def worker(mode: str, *, model_args: list[str], url: str, seconds: float,
           start_at: float) -> dict[str, Any]:
    """One client's loop: embed one frame after the other from ``start_at`` for ``seconds``."""
    from clip_state_recognition.bench.embedding import photo_like_frame

    if mode == "triton":
        from clip_state_recognition.core.triton_client import TritonEncoder

        encoder: Any = TritonEncoder(url, timeout_s=30.0)
    else:
        from clip_state_recognition.core.embedding import ClipEmbedder

        encoder = ClipEmbedder(_spec_from_args(model_args), device="cpu")
    frame = photo_like_frame(480, 640)
    encoder.embed_image(frame)
    time.sleep(max(0.0, start_at - time.time()))
    latencies = []
    stop = time.monotonic() + seconds
    while time.monotonic() < stop:
        started = time.perf_counter()
        encoder.embed_image(frame)
        latencies.append(time.perf_counter() - started)
    return {"frames": len(latencies), "seconds": seconds, "latencies": latencies}


def _triton_python() -> Path | None:
    named = os.environ.get("CLIP_STATE_TRITON_PYTHON")
    candidate = Path(named) if named else REPO_ROOT / ".venv-triton" / "bin" / "python"
    return candidate if candidate.exists() else None


def _free_ports(count: int) -> list[int]:
    import socket

    sockets = [socket.socket() for _ in range(count)]
    for sock in sockets:
        sock.bind(("127.0.0.1", 0))
    ports = [sock.getsockname()[1] for sock in sockets]
    for sock in sockets:
        sock.close()
    return ports


def _run_clients(mode: str, count: int, *, model_args: list[str], url: str,
                 seconds: float) -> list[dict[str, Any]]:
    start_at = time.time() + 8.0 + 2.0 * count
    command = [sys.executable, "-m", "clip_state_recognition.bench.triton", "worker", mode,
               "--url", url, "--seconds", str(seconds), "--start-at", str(start_at),
               "--model-args", json.dumps(model_args)]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO_ROOT))
    processes = [subprocess.Popen(command, stdout=subprocess.PIPE, env=env, cwd=REPO_ROOT)
                 for _ in range(count)]
    results = []
    for process in processes:
        output, _ = process.communicate(timeout=seconds + 300)
        if process.returncode != 0:
            raise RuntimeError(f"bench worker ({mode}) exited with {process.returncode}")
        results.append(json.loads(output))
    return results


def _row(label: str, count: int, results: list[dict[str, Any]], mean_batch: str) -> str:
    rates = [result["frames"] / result["seconds"] for result in results]
    latencies = np.concatenate([result["latencies"] for result in results]) * 1e3
    return (f"| {label} | {count} | {np.mean(rates):.1f} | {np.sum(rates):.1f} | "
            f"{np.median(latencies):.1f} | {np.percentile(latencies, 95):.1f} | {mean_batch} |")


def _model_table(key: str, python: Path, *, seconds: float, server_threads: int
                 ) -> list[str]:
    from clip_state_recognition.core.triton_client import TritonEncoder, server_batch_metrics
    from clip_state_recognition.errors import EncoderUnavailableError

    title, model_args = MODELS[key]
    http_port, grpc_port, metrics_port = _free_ports(3)
    url, metrics_url = f"http://127.0.0.1:{http_port}", f"http://127.0.0.1:{metrics_port}"
    command = [str(python), "-m", "clip_state_recognition.cli.main", "serve", *model_args,
               "--device", "cpu", "--threads", str(server_threads),
               "--http-port", str(http_port), "--grpc-port", str(grpc_port),
               "--metrics-port", str(metrics_port)]
    server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env=dict(os.environ, PYTHONPATH=str(REPO_ROOT)), cwd=REPO_ROOT,
                              start_new_session=True)
    rows = [f"### {title}", "",
            "| encoder | clients | fps per client | fps total | latency median ms | "
            "latency p95 ms | server mean batch |", "|---|---|---|---|---|---|---|"]
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                TritonEncoder(url).close()
                break
            except EncoderUnavailableError as err:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError("clip-state serve did not come up for the "
                                       "benchmark") from err
                time.sleep(0.5)
        for count in CLIENT_COUNTS:
            time.sleep(2.5)
            before = server_batch_metrics(metrics_url, "clip_state_image")
            remote = _run_clients("triton", count, model_args=model_args, url=url,
                                  seconds=seconds)
            time.sleep(2.5)
            after = server_batch_metrics(metrics_url, "clip_state_image")
            executions = after["executions"] - before["executions"]
            mean_batch = (after["inferences"] - before["inferences"]) / executions \
                if executions else 0.0
            rows.append(_row("Triton server", count, remote, f"{mean_batch:.2f}"))
        server.terminate()
        server.wait(timeout=30)
        for count in CLIENT_COUNTS:
            local = _run_clients("local", count, model_args=model_args, url="",
                                 seconds=seconds)
            rows.append(_row("local torch", count, local, "–"))
    finally:
        if server.poll() is None:
            server.kill()
    return rows + [""]


def run(*, quick: bool) -> str:
    """The Markdown section: the table per model, measured now."""
    python = _triton_python()
    header = ["## Triton encoder server: N clients on one server vs N local encoders", ""]
    if python is None:
        return "\n".join(header + ["Skipped: no `.venv-triton` (run `make triton-venv`)."])
    seconds = 5.0 if quick else 20.0
    cores = os.cpu_count() or 1
    lines = header + [
        f"Each client is a process embedding a 640x480 frame after the other for {seconds:g} "
        f"s (centre crop and HTTP round trip included), all clients at once. The server is one "
        f"`clip-state serve` on this machine (torch, CPU, {cores} thread(s), dynamic batching, "
        f"max queue delay 2 ms); each local encoder is a process with torch on 1 thread, as "
        f"the node runs it. Server and clients share this machine's {cores} cores.", ""]
    for key in (("fixture",) if quick else ("fixture", "vit-b-32")):
        lines += _model_table(key, python, seconds=seconds, server_threads=cores)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m clip_state_recognition.bench.triton worker MODE ...`` (one bench client)."""
    parser = argparse.ArgumentParser(description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    work = sub.add_parser("worker")
    work.add_argument("mode", choices=("triton", "local"))
    work.add_argument("--url", default="")
    work.add_argument("--seconds", type=float, required=True)
    work.add_argument("--start-at", type=float, required=True)
    work.add_argument("--model-args", default="[]", help="model options, as a JSON list")
    args = parser.parse_args(argv)
    result = worker(args.mode, model_args=json.loads(args.model_args), url=args.url,
                    seconds=args.seconds, start_at=args.start_at)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
