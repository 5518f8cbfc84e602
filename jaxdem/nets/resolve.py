"""Which nets a scene's species use: the given bundles, else the shipped ones, matched by mesh
(`Shape.same_mesh`) and, for two species, by pair and size ratio in either orientation."""

from __future__ import annotations

from ..shapes import Shape


def pair_nets(a: tuple, b: tuple, nets):
    """(pp nets, reversed) of species a against b: a's own nets for two copies at one size, else
    pair nets trained for (a, b, d_b / d_a), or for (b, a, d_a / d_b) (reversed: b is the
    object), from `nets` or the shipped ones."""
    from . import ContactNets
    from .bundle import pretrained, pretrained_pair

    if a == b:
        return shape_nets(a[0], nets), False
    (sa, da), (sb, db) = a, b
    given = [nets] if isinstance(nets, ContactNets) else list(nets or [])
    for rev, (x, y, s) in ((False, (sa, sb, db / da)), (True, (sb, sa, da / db))):
        for bundle in given:
            if bundle.is_pair and "pp" in bundle.nets and bundle.matches(x, y, s):
                return bundle, rev
    hit = pretrained_pair(sa, sb, db / da)
    if hit is not None:
        return pretrained(hit[0]), hit[1]
    raise ValueError(
        f"no pair nets for {sa.name} (d_eq {da:g}) against {sb.name} (d_eq {db:g}): make them with "
        f"`jaxdem nets build {sa.params.get('file', sa.name)}"
        f"{'' if sb.same_mesh(sa) else ' --shape-b ' + sb.params.get('file', sb.name)} --scale-b "
        f"{db / da:g} --out DIR`, pass them with each "
        "species' own nets (nets=[...], `--nets A B PAIR`), or use backend='exact'")


def shape_nets(shape: Shape, nets):
    """The nets of a shape: from `nets` (a ContactNets or a list of them) or shipped ones."""
    from . import ContactNets, pretrained
    from .bundle import pretrained_for

    given = [nets] if isinstance(nets, ContactNets) else list(nets or [])
    if not all(isinstance(x, ContactNets) for x in given):
        raise ValueError("nets= must be a ContactNets bundle or a list of them")
    own = [x for x in given if not x.is_pair]
    for x in own:
        if x.shape.same_mesh(shape):
            return x
    if own and len(given) == 1:
        own[0].check_shape(shape)  # names both hashes
    name = pretrained_for(shape)
    if name is None:
        source = shape.params.get("file", shape.name)
        raise ValueError(f"no nets for shape {shape.name} ({shape.hash}): make them with `jaxdem "
                         f"nets build {source} --out DIR` and pass nets=DIR (`--nets DIR`)")
    return pretrained(name)
