"""Benchmark section ``triton``: N client processes on one ``clip-state serve`` (run under
``.venv-triton``) against N local torch encoders; ``worker`` runs one client."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.serving.triton_serving import ServeOptions

REPO_ROOT = Path(__file__).resolve().parents[2]
CLIENT_COUNTS = (1, 2, 4)
CROP_REPEATS = 20
MAX_QUEUE_DELAY_MS = ServeOptions().max_queue_delay_ms
"""``clip-state serve``'s default ``--max-queue-delay-ms`` (the server here runs with it)."""
MODELS = {
    "fixture": ("fixture model (64 px, 64-d)",
                ["--model", "fixture-clip", "--model-config",
                 str(REPO_ROOT / "clip_state_recognition" / "models" / "fixture_clip")]),
    "vit-b-32": ("ViT-B-32, random weights (224 px, 512-d)",
                 ["--model", "ViT-B-32", "--pretrained", "none"]),
}


def worker(mode: str, *, model_args: list[str], url: str, seconds: float,
           start_at: float) -> dict[str, Any]:
    """One client's loop: embed one frame after the other from ``start_at`` for ``seconds``."""
    from clip_state_recognition.bench.embedding import median_seconds, photo_like_frame

    if mode == "triton":
        from clip_state_recognition.serving.triton_client import TritonEncoder

        encoder: Any = TritonEncoder(url, timeout_s=30.0)
    else:
        from clip_state_recognition.core.embedding import ClipEmbedder
        from clip_state_recognition.core.model_spec import ModelSpec

        options = dict(zip(model_args[::2], model_args[1::2]))
        encoder = ClipEmbedder(ModelSpec.from_options(
            name=options.get("--model"), pretrained=options.get("--pretrained"),
            config=options.get("--model-config")), device="cpu")
    frame = photo_like_frame(480, 640)
    encoder.embed_image(frame)
    crop: dict[str, Any] = {}
    if mode == "triton":
        crop = {"crop_ms": median_seconds(partial(encoder.crops, [frame]), repeats=CROP_REPEATS,
                                          warmup=0) * 1e3,
                "crop_size": list(encoder.image_size)}
    time.sleep(max(0.0, start_at - time.time()))
    latencies = []
    stop = time.monotonic() + seconds
    while time.monotonic() < stop:
        started = time.perf_counter()
        encoder.embed_image(frame)
        latencies.append(time.perf_counter() - started)
    return {"frames": len(latencies), "seconds": seconds, "latencies": latencies, **crop}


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


@dataclass(frozen=True)
class _Result:
    """One encoder set-up with ``clients`` clients at once."""

    encoder: str
    clients: int
    fps_per_client: float
    fps_total: float
    latency_median_ms: float
    latency_p95_ms: float
    mean_batch: float | None  # the server's frames per forward pass; None for local encoders

    @classmethod
    def of(cls, encoder: str, results: list[dict[str, Any]], mean_batch: float | None
           ) -> _Result:
        rates = [result["frames"] / result["seconds"] for result in results]
        latencies = np.concatenate([result["latencies"] for result in results]) * 1e3
        return cls(encoder=encoder, clients=len(results), fps_per_client=float(np.mean(rates)),
                   fps_total=float(np.sum(rates)),
                   latency_median_ms=float(np.median(latencies)),
                   latency_p95_ms=float(np.percentile(latencies, 95)), mean_batch=mean_batch)

    def row(self) -> str:
        batch = "–" if self.mean_batch is None else f"{self.mean_batch:.2f}"
        return (f"| {self.encoder} | {self.clients} | {self.fps_per_client:.1f} | "
                f"{self.fps_total:.1f} | {self.latency_median_ms:.1f} | "
                f"{self.latency_p95_ms:.1f} | {batch} |")


@dataclass(frozen=True)
class _ModelRun:
    """Every set-up of one model, and the client's crop time (ms, to ``crop_size``)."""

    title: str
    results: list[_Result]
    crop_ms: float
    crop_size: tuple[int, int]

    def find(self, encoder: str, clients: int) -> _Result:
        return next(result for result in self.results
                    if (result.encoder, result.clients) == (encoder, clients))


def _model_run(key: str, python: Path, *, seconds: float, server_threads: int
               ) -> _ModelRun:
    from clip_state_recognition.serving.triton_client import TritonEncoder, server_batch_metrics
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
    results: list[_Result] = []
    crops: list[dict[str, Any]] = []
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
            results.append(_Result.of("Triton server", remote, mean_batch))
            crops += remote
        server.terminate()
        server.wait(timeout=30)
        for count in CLIENT_COUNTS:
            local = _run_clients("local", count, model_args=model_args, url="",
                                 seconds=seconds)
            results.append(_Result.of("local torch", local, None))
    finally:
        if server.poll() is None:
            server.kill()
    size = crops[0]["crop_size"]
    return _ModelRun(title=title, results=results,
                     crop_ms=statistics.median(result["crop_ms"] for result in crops),
                     crop_size=(int(size[0]), int(size[1])))


def _table(run: _ModelRun) -> list[str]:
    return [f"### {run.title}", "",
            "| encoder | clients | fps per client | fps total | latency median ms | "
            "latency p95 ms | server mean batch |", "|---|---|---|---|---|---|---|",
            *[result.row() for result in run.results], ""]


def _reading(run: _ModelRun) -> str:
    """What one model's table says, in this run's figures."""
    most = max(CLIENT_COUNTS)
    server_one, local_one = run.find("Triton server", 1), run.find("local torch", 1)
    server_most, local_most = run.find("Triton server", most), run.find("local torch", most)
    ratio = server_most.fps_total / local_most.fps_total if local_most.fps_total else \
        float("nan")
    return (f"- {run.title}: one client gets {server_one.fps_per_client:.1f} fps through the "
            f"server against {local_one.fps_per_client:.1f} fps from a local encoder "
            f"(median latency {server_one.latency_median_ms:.1f} against "
            f"{local_one.latency_median_ms:.1f} ms: the crop, the HTTP round trip and the "
            "server's queue); with "
            f"{most} clients the server ran {server_most.mean_batch or 0.0:.2f} frames per "
            f"forward pass and delivered {server_most.fps_total:.1f} fps in total against "
            f"{local_most.fps_total:.1f} fps from {most} local encoders ({ratio:.2f}x).")


def _gpu_formula(run: _ModelRun) -> list[str]:
    """Static guidance for a GPU server, with the client's crop time of this run."""
    height, width = run.crop_size
    return [
        "**What to expect with a GPU server** (a formula, not a measurement: the server here "
        "runs on the CPU). Per client, with the server not saturated:",
        "",
        "    latency ≈ t_crop + RTT + S / BW + q + t_gpu(b)          fps per client ≈ 1 / latency",
        "",
        f"where `t_crop` is the client's resize and centre crop ({run.crop_ms:.1f} ms median for "
        f"a 640x480 frame to {width}x{height} px in this run), `RTT` the network round trip, `S` "
        "the bytes of one frame (`H*W*3`, 150 528 at 224 px) plus the answer (`4*D`, 2 kB for "
        "ViT-B-32), `BW` the link's bandwidth, `q` the batcher's wait (at most "
        f"`--max-queue-delay-ms`, {MAX_QUEUE_DELAY_MS:g} ms) and `t_gpu(b)` the forward pass of a "
        "batch of `b` frames. The server's total is capped by the GPU and by the shared link:",
        "",
        "    fps total ≲ min( b / t_gpu(b) ,  BW / S )           b ≈ min(N clients, "
        "--max-batch-size)",
        "",
        "`t_gpu(b)` grows far slower than `b` on a GPU until the batch fills it, so `b / "
        "t_gpu(b)` rises with the number of robots; measure `t_gpu` on the actual card (Triton's "
        "`nv_inference_compute_infer_duration_us / nv_inference_exec_count` on the metrics port) "
        "and the link (`BW / S` is about 82 frames/s for 100 Mbit/s at 224 px, whatever the GPU). "
        "Robots behind one access point share `BW`: cap each with `max_rate_hz`.",
    ]


def run(*, quick: bool) -> str:
    """The Markdown section: the table per model, measured now."""
    named = os.environ.get("CLIP_STATE_TRITON_PYTHON")
    python = Path(named) if named else REPO_ROOT / ".venv-triton" / "bin" / "python"
    header = ["## Triton encoder server: N clients on one server vs N local encoders", ""]
    if not python.exists():
        return "\n".join(header + ["Skipped: no `.venv-triton` (run `make triton-venv`)."])
    seconds = 5.0 if quick else 20.0
    cores = os.cpu_count() or 1
    lines = header + [
        f"Each client is a process embedding a 640x480 frame after the other for {seconds:g} "
        f"s (centre crop and HTTP round trip included), all clients at once. The server is one "
        f"`clip-state serve` on this machine (torch, CPU, {cores} thread(s), dynamic batching, "
        f"max queue delay {MAX_QUEUE_DELAY_MS:g} ms); each local encoder is a process with torch "
        f"on 1 thread, as the node runs it. Server and clients share this machine's {cores} "
        "cores.", ""]
    runs = [_model_run(key, python, seconds=seconds, server_threads=cores)
            for key in (("fixture",) if quick else ("fixture", "vit-b-32"))]
    for model_run in runs:
        lines += _table(model_run)
    lines += ["Reading it: the server and its clients compete for the same CPU cores here, so "
              "what the comparison shows is dynamic batching (several clients' frames in one "
              "forward pass), not a faster device.", "",
              *[_reading(model_run) for model_run in runs], "",
              *_gpu_formula(runs[-1])]
    return "\n".join(lines) + "\n"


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
