"""`jaxdem train`: classifier and regressor nets (or a potential net) of one kind trained on
datasets into a nets directory, created, extended or resumed."""

from __future__ import annotations

import argparse
import json


def cmd_train(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .data import concat_datasets, load_dataset
    from .nets import ContactNets, NetConfig, TrainConfig, train

    ds = concat_datasets([load_dataset(d) for d in args.data])
    if ds.kind != args.kind:
        raise ValueError(f"{ds.path} holds {ds.kind} samples, not {args.kind}: pass --kind {ds.kind}")
    out = Path(args.out)
    bundle = ContactNets.load(out) if (out / "meta.json").exists() else None
    if bundle is not None and not bundle.fits(ds):
        raise ValueError(f"{out} holds nets for shapes {bundle.pair_key()}, the data is for "
                         f"{ds.pair_key()}: choose another --out")
    reg_w = args.reg_width or (128 if args.kind == "pp" else 64)
    if args.net == "potential":
        return _train_potential(args, ds, out, bundle, reg_w)
    kept = _kept_classifier(bundle, args.kind, out) if args.keep_classifier else None
    cfg = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                      patience=args.patience, seed=args.seed, huber_delta=args.huber_delta,
                      relative_floor=args.relative_floor, patch=args.patch, quad=args.quad,
                      quad_coarse=args.quad_coarse, quad_newton=args.quad_newton,
                      detect=args.detect,
                      **({} if args.patch_steps is None else {"patch_steps": args.patch_steps}),
                      cls=NetConfig(args.cls_width, args.cls_depth, args.activation),
                      reg=NetConfig(reg_w, args.reg_depth, args.activation),
                      fit_classifier=kept is None)
    net, info = train(ds, cfg, ckpt=out / f"train_{args.kind}", progress=not args.quiet)
    if kept is not None:
        net.classifier = kept
        info["classifier"] = "kept from the nets this training started from"
        info["config"]["cls"] = {"width": int(kept.out.in_features), "depth": len(kept.hidden),
                                 "activation": kept.activation}
    nets = dict(bundle.nets) if bundle else {}
    meta = dict(bundle.meta) if bundle else {}
    nets[args.kind] = net
    history = info.pop("history")
    meta.setdefault("training", {})[args.kind] = info
    meta["shape"] = ds.meta["shape"]
    if ds.meta.get("shape_b"):
        meta["shape_b"] = ds.meta["shape_b"]
    ContactNets(ds.shape, nets, meta, ds.shape_b, ds.scale_b).save(out)
    (out / f"epochs_{args.kind}.json").write_text(json.dumps(history, indent=1))
    last = history[-1] if history else {}
    nll = ("kept" if info["best_val_nll"] is None else f"{info['best_val_nll']:.5f} (epoch "
           f"{info['best_epoch']['cls']})")
    print(f"{args.kind} nets -> {out}: {info['epochs_run']} epochs, best held-out classifier NLL "
          f"{nll}, regressor loss {info['best_val_reg']:.5f} (epoch {info['best_epoch']['reg']}), "
          f"last epoch {last.get('seconds', 0):.2f} s")
    return 0


def _kept_classifier(bundle, kind: str, out):
    """The classifier of `kind` in the bundle at --out, for --keep-classifier."""
    from .nets.model import ContactNet

    net = None if bundle is None else bundle.nets.get(kind)
    if not isinstance(net, ContactNet):
        raise ValueError(f"--keep-classifier keeps the {kind} classifier of the nets in {out}, "
                         f"which holds none: copy nets with one there first (e.g. "
                         f"cp -r jaxdem/nets/pretrained/sand {out})")
    return net.classifier


def _train_potential(args: argparse.Namespace, ds, out, bundle, width: int) -> int:
    from .nets import ContactNets, NetConfig
    from .nets.potential import PotentialConfig, train_potential

    if args.kind != "pp":
        raise ValueError("--net potential is a particle-particle model: use --kind pp")
    if args.patch or args.quad:
        raise ValueError("--patch and --quad add features to the classifier and regressor nets: "
                         "leave them out with --net potential")
    cfg = PotentialConfig(net=NetConfig(width, args.reg_depth, args.activation), epochs=args.epochs,
                          batch_size=args.batch_size, lr=args.lr, patience=args.patience,
                          seed=args.seed, grad_weight=args.grad_weight)
    net, info = train_potential(ds, cfg, ckpt=out / "train_pp", progress=not args.quiet)
    nets, meta = (dict(bundle.nets), dict(bundle.meta)) if bundle else ({}, {})
    nets["pp"] = net
    history = info.pop("history")
    meta.setdefault("training", {})["pp"] = info
    meta["shape"] = ds.meta["shape"]
    ContactNets(ds.shape, nets, meta, ds.shape_b, ds.scale_b).save(out)
    (out / "epochs_pp.json").write_text(json.dumps(history, indent=1))
    print(f"pp potential net -> {out}: {info['epochs_run']} epochs, best held-out loss "
          f"{info['best_val_loss']:.5f}, last epoch {history[-1]['seconds']:.2f} s")
    return 0
