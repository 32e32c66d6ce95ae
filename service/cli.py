"""`m2da-service`: the long-running M2DA inference server on Zenoh.

    m2da-service --listen tcp/127.0.0.1:7447                # peer on loopback, default checkpoint
    m2da-service --config deploy/service.toml              # settings from a file; flags override it
    m2da-service --init-untrained lite                     # create an untrained checkpoint if missing

Stops cleanly on SIGINT / SIGTERM (the Zenoh session is closed).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path

import cv2
import torch

from client.errors import ConfigError
from client.session import ZenohSettings, open_session
from m2da import checkpoint
from m2da.checkpoint import CheckpointError
from m2da.config import PRESETS, preset
from m2da.model import build, resolve_precision
from m2da.pipeline import DrivePipeline

from .config import PRECISIONS, ServiceConfig
from .server import Service

log = logging.getLogger("m2da.service")
SWITCH_INTERVAL_S = 2e-4  # GIL hand-over between Zenoh's callbacks and the model thread (Python's default: 5 ms)


def parse_config(argv: list[str] | None = None) -> ServiceConfig:
    parser = argparse.ArgumentParser(prog="m2da-service", description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, help="service config (TOML, see deploy/service.toml)")
    parser.add_argument("--namespace")
    parser.add_argument("--service-id")
    parser.add_argument("--checkpoint", help="safetensors checkpoint")
    parser.add_argument("--init-untrained", choices=PRESETS,
                        help="create an untrained checkpoint of this preset when the checkpoint is missing")
    parser.add_argument("--device")
    parser.add_argument("--precision", choices=PRECISIONS)
    parser.add_argument("--threads", type=int)
    parser.add_argument("--deadline-ms", type=float, help="time a frame's parts may take to arrive")
    parser.add_argument("--max-batch", type=int)
    ZenohSettings.add_arguments(parser)
    args = parser.parse_args(argv)
    base = ServiceConfig.from_file(args.config) if args.config else ServiceConfig()
    return base.replace(zenoh=ZenohSettings.from_args(args, base.zenoh), namespace=args.namespace,
                        service_id=args.service_id, checkpoint=args.checkpoint, init_untrained=args.init_untrained,
                        device=args.device, precision=args.precision, threads=args.threads,
                        deadline_ms=args.deadline_ms, max_batch=args.max_batch)


def ensure_checkpoint(cfg: ServiceConfig) -> Path:
    """The checkpoint path; with init_untrained set and no file there, an untrained model of
    that preset is written first (and said so)."""
    path = Path(cfg.checkpoint)
    if path.exists() or not cfg.init_untrained:
        return path
    torch.manual_seed(0)
    model = build(preset(cfg.init_untrained))
    checkpoint.save(path, model, {"trained": "false", "preset": cfg.init_untrained,
                                  "note": "untrained: random weights written by m2da-service --init-untrained"})
    log.warning("no checkpoint at %s: wrote an UNTRAINED %r model there (it will not drive well)", path,
                cfg.init_untrained)
    return path


def load_pipeline(cfg: ServiceConfig) -> tuple[DrivePipeline, dict]:
    path = ensure_checkpoint(cfg)
    meta = checkpoint.read_metadata(path)
    cfg.precision = resolve_precision(cfg.precision, cfg.device)
    pipeline = DrivePipeline.from_checkpoint(str(path), cfg.precision, cfg.device,
                                              forget_after_s=cfg.forget_after_s)
    info = {**{k: v for k, v in meta.items() if k != checkpoint.CONFIG_KEY}, "path": str(path),
            "digest": checkpoint.digest(path), "trained": meta.get("trained", "true") == "true"}
    return pipeline, info


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = parse_config(argv)
        torch.set_num_threads(cfg.threads)
        cv2.setNumThreads(1)  # sensor parts are cropped in parallel callbacks; no second thread pool
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        pipeline, ckpt = load_pipeline(cfg)
        zenoh_config = cfg.zenoh.config()
    except (ConfigError, CheckpointError, ValueError) as exc:
        print(f"m2da-service: {exc}", file=sys.stderr)
        return 2
    log.info("checkpoint %s (%s, digest %s), %s on %s with %d threads", ckpt["path"],
             "trained" if ckpt["trained"] else "UNTRAINED", ckpt["digest"][:12], cfg.precision, cfg.device,
             cfg.threads)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(zenoh_config)
    except ConfigError as exc:
        print(f"m2da-service: {exc}", file=sys.stderr)
        return 2
    service = Service(cfg, pipeline, ckpt)
    try:
        service.start(session)
        log.info("ready")
        service.run(stop)
        log.info("stopping: %s", service.info()["counters"])
    finally:
        service.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
