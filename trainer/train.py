"""The training loop: reads top to bottom (nanoGPT-style), writes the run directory
(`trainer.rundir`), stops cleanly on a cancel file or SIGTERM, resumes from its last
checkpoint with the same losses as an uninterrupted run."""

from __future__ import annotations

import copy
import json
import os
import signal
import time

import numpy as np
import torch

from pipeline.config import ConfigError
from trainer.config import TrainConfig
from trainer.evaluate import evaluate_all, model_describer, sift_describe
from trainer.models import export_torchscript
from trainer.pairs import source_kind
from trainer.pca import with_pca
from trainer.rundir import RunDir
from trainer.session import Session, lr_at

# sampling streams apart from the epochs' ([seed, epoch]) for the side passes
PCA_STREAM, CALIBRATION_STREAM = 1_000_001, 1_000_002


class NonFiniteLoss(RuntimeError):
    """Too many consecutive NaN/inf losses: the run cannot recover by skipping steps."""


def _evaluate(session: Session, model: torch.nn.Module) -> dict[str, float]:
    cfg = session.cfg
    return evaluate_all(
        model_describer(model, session.device, cfg.eval_batch),
        list(cfg.test),
        max_sets=cfg.eval_max_sets,
    )


def _matching(run: RunDir, cfg: TrainConfig, model: torch.nn.Module, step: int, stop) -> None:
    """The image-matching evaluation of the finished model beside SIFT and RootSIFT on
    `cfg.matching`'s sources: matching.json ({source: {group: {descriptor: figures}}}) and
    one metrics line `{"step", "matching": ...}`. The model is already saved: a source that
    cannot be read is logged and left out (`{"error": ...}`), a cancel stops the evaluation,
    and the run is done either way."""
    from trainer.describe import at_keypoints, network_describer, rootsift_features, sift_features
    from trainer.matching import evaluate_pairs
    from trainer.pairs import source_label, source_pairs

    describers = {
        "sift": sift_features,
        "rootsift": rootsift_features,
        # on the device it trained on (the CPU's default would move a GPU model off it)
        "model": at_keypoints(
            network_describer(model, next(model.parameters()).device), cfg.magnification
        ),
    }

    def watched(pairs, label):
        for k, pair in enumerate(pairs):
            if stop["signal"] or run.cancel_requested():
                raise InterruptedError
            if k % 5 == 0:
                run.status("running", message=f"matching on {label}: pair {k + 1} of {len(pairs)}")
            yield pair

    out = {}
    for spec in cfg.matching:
        label = source_label(spec, out)
        try:
            _, pairs = source_pairs(spec)  # the sources' own seed: every run scores the same
            out[label] = evaluate_pairs(
                describers, pairs, progress=lambda ps, lb=label: watched(ps, lb)
            )
        except InterruptedError:
            run.log(f"matching cancelled during {label}; the model is saved")
            break
        except (OSError, ValueError, KeyError, TypeError) as exc:
            out[label] = {"error": f"{type(exc).__name__}: {exc}"}
            run.log(f"matching on {label} failed: {exc}")
            continue
        a = out[label].get("all") or next(iter(out[label].values()), {})
        run.log(
            f"matching on {label} ({len(pairs)} pairs), MMA@3 / AUC@3: "
            + ", ".join(
                f"{d} {100 * r['mma@3']:.1f} / {100 * r['auc@3']:.1f}" for d, r in a.items()
            )
        )
    run.write_json(RunDir.MATCHING, out)
    run.metric(step=step, epoch=cfg.epochs, matching=out)


def _described(data, spec) -> str:
    """One dataset for the log: its sets (of how many views, when some were chosen)."""
    colour = ", RGB" if data.channels == 3 else ""
    if not spec.views:
        return f"{data.name}: {data.n_sets} sets{colour}"
    used = len(data.usable(1))
    return f"{data.name}: {used} sets of {len(spec.views)} of {len(data.view_names)} views{colour}"


def _calibrated_copy(session: Session, n_batches: int = 20) -> torch.nn.Module:
    """The untrained model as training sees it: a copy whose BatchNorm statistics are
    measured on `n_batches` training batches, weights untouched. (Fresh running statistics
    are 0 / 1, which makes a new network a random projection of the normalised pixels —
    not the network that training starts from.)"""
    model = copy.deepcopy(session.model).train()
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.momentum = None  # cumulative average over the calibration batches
            m.reset_running_stats()
    rng = np.random.default_rng([session.cfg.seed, CALIBRATION_STREAM])
    with torch.no_grad():
        for k in range(n_batches):
            model(session.batch(rng, k, k).x.flatten(0, 1))
    return model.eval()


def _features(session: Session, n_batches: int = 8) -> torch.Tensor:
    """The model's (pre-PCA) outputs over sampled, unaugmented training batches: of every
    dataset as training mixes them, or of `pca_dataset` alone (HardNet8-PT: Liberty)."""
    feats = []
    rng = np.random.default_rng([session.cfg.seed, PCA_STREAM])
    session.model.eval()
    with torch.no_grad():
        for k in range(n_batches):
            if session.cfg.pca_dataset < 0:
                x = session.batch(rng, k, k, augment=False).x
            else:
                x = session.plain_batch(rng, session.cfg.pca_dataset)
            feats.append(session.model.embed(x.flatten(0, 1)))
    return torch.cat(feats)


def _save_checkpoint(run: RunDir, session: Session, step: int, acc: dict, name: str) -> None:
    state = {
        "model": session.model.state_dict(),
        "opt": session.opt.state_dict(),
        "step": step,
        "acc": acc,
    }
    tmp = run.file(f"checkpoints/.{name}.tmp")
    torch.save(state, tmp)
    os.replace(tmp, run.file(f"checkpoints/{name}"))


def _save_untrained(run: RunDir, fresh: torch.nn.Module, calibrated: torch.nn.Module) -> None:
    tmp = run.file(f".{RunDir.UNTRAINED}.tmp")
    torch.save({"fresh": fresh.state_dict(), "calibrated": calibrated.state_dict()}, tmp)
    os.replace(tmp, run.file(RunDir.UNTRAINED))


def _save_set_losses(run: RunDir, session: Session, acc: dict) -> None:
    arrays = {}
    for k, (total, count) in acc.items():
        with np.errstate(invalid="ignore", divide="ignore"):
            arrays[f"mean_edge_{k}"] = (total / count).astype(np.float32)
        arrays[f"count_{k}"] = count.astype(np.int64)
    arrays["margin"] = np.float32(session.cfg.loss_margin)
    tmp = run.file(".set_losses.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, run.file(RunDir.LOSSES))


def train(cfg: TrainConfig, out: str, resume: bool = False) -> dict:
    """Train as `cfg` says into run directory `out`; returns the final status.

    A new run refuses a directory that already holds a run; `resume=True` continues the run
    in `out` from its last checkpoint with the config saved there.
    """
    for spec in cfg.matching if cfg else ():
        source_kind(spec)  # a wrong source fails now, not after the training
    run = RunDir(out)
    if resume:
        try:
            with open(run.file(RunDir.CONFIG)) as f:
                cfg = TrainConfig.from_dict(json.load(f))
        except FileNotFoundError:
            raise ConfigError(f"nothing to resume: {out} has no config.json") from None
    elif os.path.exists(run.file(RunDir.CONFIG)):
        raise ConfigError(f"{out} already holds a run; pass --resume or another --out")
    else:
        with open(run.file(RunDir.CONFIG), "w") as f:
            f.write(cfg.to_json())
    run.status("starting", message="loading data")
    stop = {"signal": False}
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.update(signal=True))
    try:
        return _run(cfg, run, resume, stop)
    except KeyboardInterrupt:
        run.status("cancelled", message="interrupted")
        raise
    except Exception as exc:
        run.status("failed", message=f"{type(exc).__name__}: {exc}")
        run.log(f"failed: {type(exc).__name__}: {exc}")
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(cfg: TrainConfig, run: RunDir, resume: bool, stop: dict) -> dict:
    session = Session(cfg)
    spe, total = cfg.steps_per_epoch(), cfg.total_steps()
    acc = {k: (np.zeros(d.n_sets), np.zeros(d.n_sets)) for k, d in enumerate(session.datas)}
    step = 0
    ckpt = run.file("checkpoints/last.pt")
    if resume and os.path.exists(ckpt):
        state = torch.load(ckpt, weights_only=False, map_location=session.device)
        session.model.load_state_dict(state["model"])
        session.opt.load_state_dict(state["opt"])
        step, acc = state["step"], state["acc"]
        run.log(f"resumed at step {step}")
    run.log(
        f"device {session.device}, {total} steps of {cfg.batch_size} pairs, model "
        f"{cfg.model}, sampler {cfg.sampler}, "
        + ", ".join(_described(d, spec) for d, spec in zip(session.datas, cfg.datasets))
    )
    channels = session.model.in_channels
    if any(d.channels != channels for d in session.datas):
        run.log(
            f"note: {cfg.model} takes {'RGB' if channels == 3 else 'grey'} patches; "
            + (
                "grey data is repeated into 3 channels"
                if channels == 3
                else "RGB data is fed as its luminance"
            )
        )
    if step == 0:
        calibrated = _calibrated_copy(session)
        _save_untrained(run, session.model, calibrated)
    if step == 0 and cfg.test:
        if cfg.sift_baseline:
            run.metric(
                step=0,
                epoch=0,
                descriptor="sift",
                eval=evaluate_all(sift_describe, list(cfg.test), max_sets=cfg.eval_max_sets),
            )
        # Two untrained baselines, named for what they are: the network as initialised
        # (BatchNorm's running statistics 0 / 1: a random projection of the normalised
        # pixels) and the same weights with statistics measured on data, which is the
        # network training starts from (the curve's first point, the thesis' baseline).
        run.metric(
            step=0, epoch=0, descriptor="untrained_fresh", eval=_evaluate(session, session.model)
        )
        run.metric(step=0, epoch=0, descriptor="model", eval=_evaluate(session, calibrated))
    nonfinite, window, t_log, last_beat = 0, [], time.perf_counter(), 0.0
    while step < total:
        epoch, k0 = divmod(step, spe)
        rng = session.rng(epoch)
        session.mixture.start_epoch(rng)
        for k in range(k0):  # replay this epoch's draws up to the resumed step
            session.mixture.next(rng, k)
        if k0 == 0 and epoch == cfg.epochs - 1:  # per-set edges come from the last epoch
            acc = {k: (np.zeros(d.n_sets), np.zeros(d.n_sets)) for k, d in enumerate(session.datas)}
        for k in range(k0, spe):
            batch = session.batch(rng, step, k)
            loss, edge = session.step(batch.x, lr_at(cfg, step, total))
            step += 1
            if edge is None:
                nonfinite += 1
                run.metric(step=step, epoch=epoch, nonfinite_loss=loss)
                if nonfinite >= cfg.max_nonfinite:
                    raise NonFiniteLoss(
                        f"{nonfinite} consecutive non-finite losses at step "
                        f"{step}: lower lr ({cfg.lr}) or check the data"
                    )
                continue
            nonfinite = 0
            window.append(loss)
            if epoch == cfg.epochs - 1:
                e, off = edge.cpu().numpy(), 0
                for i, sets in batch.parts:
                    np.add.at(acc[i][0], sets, e[off : off + len(sets)])
                    np.add.at(acc[i][1], sets, 1)
                    off += len(sets)
            now = time.perf_counter()
            if step % cfg.log_every == 0 or step == total:
                run.metric(
                    step=step,
                    epoch=epoch,
                    loss=float(np.mean(window)),
                    lr=lr_at(cfg, step - 1, total),
                    pairs_per_s=len(window) * cfg.batch_size / (now - t_log),
                )
                window, t_log = [], now
            if now - last_beat > 1.0 or step == total:
                run.status(
                    "running",
                    step=step,
                    total_steps=total,
                    epoch=epoch,
                    progress=step / total,
                    loss=loss,
                    message=f"epoch {epoch + 1}",
                )
                last_beat = now
            if stop["signal"] or run.cancel_requested():
                _save_checkpoint(run, session, step, acc, "last.pt")
                run.log(f"cancelled at step {step}")
                return run.status(
                    "cancelled",
                    step=step,
                    progress=step / total,
                    message=f"cancelled at step {step}; --resume continues",
                )
            if k == spe - 1:
                _save_checkpoint(run, session, step, acc, f"epoch_{epoch + 1}.pt")
                _save_checkpoint(run, session, step, acc, "last.pt")
                if cfg.test:
                    res = _evaluate(session, session.model)
                    run.metric(step=step, epoch=epoch + 1, descriptor="model", eval=res)
                    run.log(
                        f"epoch {epoch + 1}: "
                        + ", ".join(f"{n} {100 * v:.2f}" for n, v in res.items())
                    )
    model = session.model
    if cfg.pca_dim:
        model = with_pca(model, _features(session), cfg.pca_dim)
        if cfg.test:
            run.metric(
                step=step, epoch=cfg.epochs, descriptor="model+pca", eval=_evaluate(session, model)
            )
    model.eval()
    torch.save(model.state_dict(), run.file(RunDir.MODEL))
    # 1e-3: a model trained for a handful of steps has near-zero outputs, whose unit rows
    # amplify float rounding; `python -m trainer export` checks at 1e-5.
    diff = export_torchscript(model, run.file("model.ts"), tolerance=1e-3)
    run.log(f"model.ts: TorchScript, max |difference| to the model {diff:.1e}")
    _save_set_losses(run, session, acc)
    if cfg.matching:
        _matching(run, cfg, model, step, stop)
    run.log(f"done: {run.file('model.pt')}")
    return run.status("done", step=step, total_steps=total, progress=1.0, message="done")
