"""Single-node mutants of a Python module: mutmut's node operators plus a few aimed at tensor maths (libcst).

Each mutant changes one node of the source and is named by a stable key (the enclosing function,
the changed line before and after, and an occurrence count), so the reasons given for equivalent
mutants in ``equivalent.json`` survive edits elsewhere in the file.

Operators, from mutmut (``mutmut.mutation.mutators``, used as a library): numbers +1, True/False,
binary/comparison/boolean operator swaps (+↔-, *↔/, <↔<=, ==↔!=, and↔or, ...), ``is``/``in``
negation, ``not``/``~`` removal, augmented to plain assignment, and a ternary forced down each arm.
Added here, for the ways tensor code goes wrong: a bare call statement or a store into an
attribute or element deleted (``zero_grad()``, ``copy_``, ``p.grad = None``; a store into a
plain name is not), a keyword argument dropped (``dim=``, ``keepdim=``, ``max=``), two adjacent
positional arguments swapped (γ and λ, terminated and truncated), ``min``↔``max`` and
``mean``↔``sum``, a ``.detach()`` removed and a function decorator removed (``@torch.no_grad()``).
Not mutated: strings (labels and messages, not maths), docstrings, annotations, imports,
``raise`` and ``assert`` statements, and mutmut's ``x = None`` and argument-to-None mutants
(each only crashes).
"""

from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import libcst as cst
from libcst.metadata import CodeRange, MetadataWrapper, PositionProvider
from mutmut.mutation import mutators as mm

_EMPTY = cst.Module([])
_SWAPPED_CALLS = {"min": "max", "max": "min", "amin": "amax", "amax": "amin", "mean": "sum", "sum": "mean"}
# Calls whose positional arguments commute or only pair up loops and shapes: a swap there is noise.
_NO_SWAP = {"zip", "enumerate", "range", "isinstance", "getattr", "setattr", "hasattr", "max", "min"}
_NO_SWAP |= {"transpose", "reshape", "view", "permute", "expand", "register_buffer"}
_KEPT_DECORATORS = {"property", "staticmethod", "classmethod", "dataclass", "overload"}


@dataclass(frozen=True)
class Mutant:
    """One mutated copy of a module's source."""

    key: str
    """Stable name: ``function | line before | line after`` (+ ``#k`` for the k-th repeat)."""
    scope: str
    """Qualified name of the enclosing function or class (``<module>`` outside any)."""
    line: int
    """1-based line of the change in the original source."""
    operator: str
    before: str
    """The changed line, stripped, as it was."""
    after: str
    """The changed line, stripped, as mutated (empty when the line was deleted)."""
    source: str
    """The whole mutated module."""


def _func_name(call: cst.Call) -> cst.Name | None:
    """The called name node: ``f`` of ``f(...)`` or ``attr`` of ``x.attr(...)``."""
    if isinstance(call.func, cst.Name):
        return call.func
    if isinstance(call.func, cst.Attribute):
        return call.func.attr
    return None


def op_min_max_mean_sum(node: cst.Call) -> Iterable[cst.CSTNode]:
    """``torch.min``↔``torch.max``, ``.mean()``↔``.sum()`` (and ``amin``/``amax``)."""
    name = _func_name(node)
    if name is not None and name.value in _SWAPPED_CALLS:
        yield node.with_deep_changes(name, value=_SWAPPED_CALLS[name.value])


def op_drop_keyword(node: cst.Call) -> Iterable[cst.CSTNode]:
    """Each keyword argument left out in turn (``keepdim=True``, ``dim=...``, ``max=1.0``)."""
    for i, arg in enumerate(node.args):
        if arg.keyword is not None:
            args = [*node.args[:i], *node.args[i + 1 :]]
            if args:
                args[-1] = args[-1].with_changes(comma=cst.MaybeSentinel.DEFAULT)
            yield node.with_changes(args=args)


def op_swap_positional(node: cst.Call) -> Iterable[cst.CSTNode]:
    """Two adjacent positional arguments exchanged (a mis-wired call)."""
    name = _func_name(node)
    if name is not None and name.value in _NO_SWAP:
        return
    args = list(node.args)
    for i in range(len(args) - 1):
        a, b = args[i], args[i + 1]
        positional = a.keyword is None and b.keyword is None and not a.star and not b.star
        if positional and _EMPTY.code_for_node(a.value) != _EMPTY.code_for_node(b.value):
            swapped = [*args[:i], a.with_changes(value=b.value), b.with_changes(value=a.value), *args[i + 2 :]]
            yield node.with_changes(args=swapped)


def op_drop_detach(node: cst.Call) -> Iterable[cst.CSTNode]:
    """``x.detach()`` -> ``x`` (a gradient that should have been cut flows on)."""
    if isinstance(node.func, cst.Attribute) and node.func.attr.value == "detach" and not node.args:
        yield node.func.value


def op_delete_call_statement(node: cst.Expr) -> Iterable[cst.CSTNode]:
    """A bare call statement (``opt.zero_grad()``, ``p.copy_(...)``) replaced by ``pass``."""
    if isinstance(node.value, cst.Call):
        yield cst.Pass()


def op_delete_store(node: cst.Assign) -> Iterable[cst.CSTNode]:
    """A store into an attribute or an element (``p.grad = None``, ``adv[t] = acc``) replaced by ``pass``."""
    if all(isinstance(t.target, cst.Attribute | cst.Subscript) for t in node.targets):
        yield cst.Pass()


def removable_decorators(node: cst.FunctionDef) -> list[cst.Decorator]:
    """The decorators a mutant may drop: all but the structural ones (property, staticmethod, ...)."""
    out = []
    for dec in node.decorators:
        inner = dec.decorator.func if isinstance(dec.decorator, cst.Call) else dec.decorator
        name = inner.attr.value if isinstance(inner, cst.Attribute) else getattr(inner, "value", "")
        if name not in _KEPT_DECORATORS:
            out.append(dec)
    return out


Operator = tuple[type, Callable[..., Iterable[cst.CSTNode]]]
OPERATORS: list[Operator] = [
    (cst.BaseNumber, mm.operator_number),
    (cst.Name, mm.operator_name),
    (cst.AugAssign, mm.operator_augmented_assignment),
    (cst.UnaryOperation, mm.operator_remove_unary_ops),
    (cst.CSTNode, mm.operator_keywords),
    (cst.CSTNode, mm.operator_swap_op),
    (cst.IfExp, mm.operator_if_exp),
    (cst.Call, op_min_max_mean_sum),
    (cst.Call, op_drop_keyword),
    (cst.Call, op_swap_positional),
    (cst.Call, op_drop_detach),
    (cst.Expr, op_delete_call_statement),
    (cst.Assign, op_delete_store),
]


class _Collector(cst.CSTVisitor):
    """Walks a module and records (node, replacement, operator, enclosing qualname) for every mutable node."""

    METADATA_DEPENDENCIES = (PositionProvider,)

    def __init__(self) -> None:
        self.found: list[tuple[CodeRange, str | None, str, str]] = []
        self.scope: list[str] = []

    def on_visit(self, node: cst.CSTNode) -> bool:
        if isinstance(node, cst.Annotation | cst.Import | cst.ImportFrom | cst.Raise | cst.Assert):
            return False
        if isinstance(node, cst.Expr) and isinstance(node.value, cst.BaseString):
            return False  # a docstring
        if isinstance(node, cst.BaseString):
            return False
        where = self.get_metadata(PositionProvider, node)
        scope = ".".join(self.scope) or "<module>"
        for kind, op in OPERATORS:
            if isinstance(node, kind):
                for new in op(node):
                    self.found.append((where, _EMPTY.code_for_node(new), op.__name__, scope))
        if isinstance(node, cst.FunctionDef):
            for dec in removable_decorators(node):
                self.found.append((self.get_metadata(PositionProvider, dec), None, "op_drop_decorator", scope))
        if isinstance(node, cst.ClassDef | cst.FunctionDef):
            self.scope.append(node.name.value)
        return True

    def on_leave(self, original_node: cst.CSTNode) -> None:
        if isinstance(original_node, cst.ClassDef | cst.FunctionDef):
            self.scope.pop()


def _changed_line(before: str, after: str) -> tuple[str, str]:
    """The first changed line of a one-node edit, before and after (stripped)."""
    a, b = before.splitlines(), after.splitlines()
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, a, b, autojunk=False).get_opcodes():
        if tag != "equal":
            old = a[i1].strip() if i1 < i2 else ""
            new = b[j1].strip() if j1 < j2 else ""
            return old, new
    return "", ""


def _splice(lines: list[str], where: CodeRange, code: str | None) -> str:
    """The source with the text at ``where`` replaced by ``code`` (None: the whole lines removed)."""
    start, end = where.start, where.end
    head, tail = lines[: start.line - 1], lines[end.line :]
    if code is None:
        return "".join(head + tail)
    first, last = lines[start.line - 1], lines[end.line - 1]
    return "".join([*head, first[: start.column] + code + last[end.column :], *tail])


def mutants(source: str) -> Iterator[Mutant]:
    """Every mutant of ``source`` (in source order); mutants that do not change the code are skipped.

    Each is the original text with one node's span replaced by the mutated node's code (fast, and
    it leaves every other byte as it was); one that would not compile is skipped.
    """
    wrapper = MetadataWrapper(cst.parse_module(source))
    collector = _Collector()
    wrapper.visit(collector)
    lines = source.splitlines(keepends=True)
    seen: dict[str, int] = {}
    for where, new_code, op, scope in collector.found:
        code = _splice(lines, where, new_code)
        if code == source:
            continue
        try:
            compile(code, "<mutant>", "exec")
        except SyntaxError:
            continue
        old_line, new_line = _changed_line(source, code)
        base = f"{scope} | {old_line} | {new_line}"
        seen[base] = seen.get(base, 0) + 1
        key = base if seen[base] == 1 else f"{base} #{seen[base]}"
        name = op.removeprefix("operator_").removeprefix("op_")
        yield Mutant(key, scope, where.start.line, name, old_line, new_line, code)
