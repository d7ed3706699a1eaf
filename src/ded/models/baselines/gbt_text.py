"""A LightGBM model text checked before LightGBM's parser sees it (issue 32: a text cut short crashed
the process with a segfault, a non-number in ``leaf_value`` aborted it).

LightGBM's C++ parser trusts its input: ``tree_sizes`` are byte counts it seeks by, child indices are
followed without bounds, a damaged parameter section can abort it. So a booster text is read here
first, line by line, and refused unless it is a whole regression model of ours: the header's feature
names, one ``Tree=`` block per ``tree_sizes`` entry of exactly that many bytes, in each tree
``num_leaves`` leaves with arrays of the right lengths, numbers that parse (NaN never; an infinity
only as a threshold), split features that exist, numerical decision types, children that form one
tree rooted at node 0 (every internal node reached once), leaf values of at most ``MAX_LEAF_M`` in
magnitude, and the closing ``end of trees``. LightGBM is then given not the stored text but one
written again from the checked fields alone (what prediction reads: the header, each tree's splits,
thresholds, children, leaf values and shrinkage), so no unchecked byte ever reaches its parser;
measured on a tiny model, its predictions are those of the stored text to the bit.
"""

from __future__ import annotations

import re

import numpy as np

from ded.errors import DedError

MAX_LEAVES = 131072  # LightGBM's own bound on num_leaves
MAX_LEAF_M = 1000.0  # a residual from constant velocity at 5 s is metres, never kilometres
SPLIT_ARRAYS = ("split_feature", "threshold", "decision_type", "left_child", "right_child")


def check_booster_text(data: bytes, where: str, feature_names: tuple[str, ...]) -> str:
    """``data`` as text if it is a whole LightGBM regression model on ``feature_names``; else a DedError
    naming ``where`` and what is wrong."""
    def refuse(what: str) -> DedError:
        return DedError(f"{where}: the booster text is not a whole LightGBM model ({what}); the checkpoint is "
                        "damaged, fit the model again with `ded train --model gbt`.")

    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        raise refuse(f"byte {error.start} is not UTF-8") from None
    if not text.startswith("tree\n"):
        raise refuse("it does not begin with 'tree'")
    end = text.find("\nend of trees")
    if end < 0:
        raise refuse("no 'end of trees': it is cut short")
    first = text.find("\nTree=")
    header = _fields(text[: first if first >= 0 else end])
    names = header.get("feature_names", "").split()
    if tuple(names) != feature_names:
        raise DedError(f"{where}: the trees were fitted on other features ({' '.join(names)[:60] or 'none'}...) than "
                       f"the {len(feature_names)} this version of ded computes; fit the model again.")
    if header.get("max_feature_idx") != str(len(feature_names) - 1):
        raise refuse(f"max_feature_idx is {header.get('max_feature_idx')!r}")
    if header.get("objective", "").split() != ["regression"] or header.get("num_class") != "1" \
            or header.get("num_tree_per_iteration") != "1":
        raise refuse("it is not a single-output regression model")
    infos = header.get("feature_infos", "").split()
    if len(infos) != len(feature_names) or not all(_INFO.fullmatch(info) for info in infos):
        raise refuse("its feature_infos are not one numerical range per feature")
    sizes = _numbers(header.get("tree_sizes", ""), "tree_sizes", refuse, integral=True)
    body = text[first + 1: end + 1] if first >= 0 else ""
    at, trees = 0, []
    for index, size in enumerate(sizes):
        block = body[at: at + int(size)]
        if len(block.encode("utf-8")) != size or not block.startswith(f"Tree={index}\n"):
            raise refuse(f"tree {index} is not the {int(size)} bytes tree_sizes gives it")
        trees.append(_tree_text(index, _check_tree(_fields(block), index, len(feature_names), refuse)))
        at += int(size)
    if body[at:].strip():
        raise refuse("text after the last tree that tree_sizes does not count")
    head = (f"tree\nversion=v4\nnum_class=1\nnum_tree_per_iteration=1\nlabel_index=0\n"
            f"max_feature_idx={len(feature_names) - 1}\nobjective=regression\nfeature_names={' '.join(names)}\n"
            f"feature_infos={' '.join(infos)}\ntree_sizes={' '.join(str(len(t.encode())) for t in trees)}\n\n")
    return head + "".join(trees) + "end of trees\n"


_NUMBER = r"-?(?:inf|\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"
_INFO = re.compile(rf"none|\[{_NUMBER}:{_NUMBER}\]")


def _tree_text(index: int, tree: dict[str, np.ndarray]) -> str:
    """One tree written again from its checked arrays (numbers by ``repr``: they read back exactly)."""
    def joined(values: np.ndarray, integral: bool) -> str:
        return " ".join(str(int(v)) if integral else repr(float(v)) for v in values)

    lines = [f"Tree={index}", f"num_leaves={len(tree['leaf_value'])}", "num_cat=0"]
    for name in SPLIT_ARRAYS:
        if name in tree:
            lines.append(f"{name}={joined(tree[name], name != 'threshold')}")
    lines += [f"leaf_value={joined(tree['leaf_value'], False)}", "is_linear=0",
              f"shrinkage={repr(float(tree['shrinkage'][0]))}"]
    return "\n".join(lines) + "\n\n\n"


def _fields(block: str) -> dict[str, str]:
    return dict(line.split("=", 1) for line in block.splitlines() if "=" in line)


def _numbers(cell: str, name: str, refuse, integral: bool = False, infinite: bool = False) -> np.ndarray:
    """The numbers of a field; NaN never, an infinity only where ``infinite`` (LightGBM writes a split
    that sends every value one way with an infinite threshold)."""
    try:
        values = np.array([float(v) for v in cell.split()], dtype=np.float64)
    except ValueError:
        raise refuse(f"{name} holds a value that is not a number") from None
    if np.isnan(values).any() or (not infinite and np.isinf(values).any()) or (integral and (values != np.round(values)).any()):
        raise refuse(f"{name} holds a value that is not a finite {'integer' if integral else 'number'}")
    return values


def _check_tree(tree: dict[str, str], index: int, n_features: int, refuse) -> dict[str, np.ndarray]:
    """One ``Tree=`` block: sizes, numbers and a tree shape LightGBM can walk; returns its checked arrays."""
    where = f"tree {index}"
    leaves = _numbers(tree.get("num_leaves", ""), f"{where} num_leaves", refuse, integral=True)
    if len(leaves) != 1 or not 1 <= leaves[0] <= MAX_LEAVES:
        raise refuse(f"{where} num_leaves is {tree.get('num_leaves')!r}; expected 1 .. {MAX_LEAVES}")
    n = int(leaves[0])
    if tree.get("num_cat", "0").strip() != "0" or tree.get("is_linear", "0").strip() != "0":
        raise refuse(f"{where} has categorical or linear parts, which ded's trees never have")
    shrinkage = _numbers(tree.get("shrinkage", "1"), f"{where} shrinkage", refuse)
    value = _numbers(tree.get("leaf_value", ""), f"{where} leaf_value", refuse)
    if len(value) != n or len(shrinkage) != 1:
        raise refuse(f"{where} leaf_value holds {len(value)} values for {n} leaves")
    if np.abs(value).max() > MAX_LEAF_M:
        raise refuse(f"{where} has a leaf value of {float(np.abs(value).max()):g} m; expected at most {MAX_LEAF_M:g}")
    checked = {"leaf_value": value, "shrinkage": shrinkage}
    if n == 1:
        return checked
    arrays = {name: _numbers(tree.get(name, ""), f"{where} {name}", refuse, integral=name != "threshold",
                             infinite=name == "threshold")
              for name in SPLIT_ARRAYS}
    if any(len(values) != n - 1 for values in arrays.values()):
        raise refuse(f"{where}: its split arrays do not each hold num_leaves - 1 = {n - 1} values")
    decision = arrays["decision_type"].astype(np.int64)
    # LightGBM's bits: 1 categorical (ours have none), 2 default-left, 4..8 the missing type (0, 1, 2)
    if decision.min() < 0 or decision.max() > 15 or (decision & 1).any() or ((decision >> 2) & 3 == 3).any():
        raise refuse(f"{where} has a decision_type LightGBM's numerical trees do not use")
    feature = arrays["split_feature"]
    if feature.min() < 0 or feature.max() >= n_features:
        raise refuse(f"{where} splits on a feature that does not exist")
    children = np.concatenate([arrays["left_child"], arrays["right_child"]]).astype(np.int64)
    if children.min() < -n or children.max() > n - 2:
        raise refuse(f"{where} has a child index outside the tree")
    internal = children[children >= 0]
    leaves_reached = ~children[children < 0]
    # a tree rooted at node 0: every other internal node, and every leaf, is some node's child exactly once
    if (np.sort(internal).tolist() != list(range(1, n - 1))
            or np.sort(leaves_reached).tolist() != list(range(n))):
        raise refuse(f"{where}'s children do not form one tree")
    return {**checked, **arrays}


__all__ = ["MAX_LEAF_M", "MAX_LEAVES", "check_booster_text"]
