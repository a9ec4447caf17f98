"""The token parser of ground expressions: Python's tokens turned into a tree of
:class:`_N` by recursive descent over Python's arithmetic grammar (never ``eval``), with
the node and nesting limits; anything outside the grammar or the whitelist is diagnosed
with Python's :mod:`ast`, so the error names the construct (``Attribute``,
``Subscript``, ``Lambda``, ...). The checked entry point is
:func:`taichi_vehicle.ground.syntax._parse`.
"""

from __future__ import annotations

import ast
import difflib
import io
import keyword
import math
import tokenize

from .errors import _Problem
from .rules import CONSTANTS, FUNCTIONS, MAX_DEPTH, MAX_NODES

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}


class _N:
    """A node of the parsed tree. ``kind``: num (``a`` the value), name (``a`` the name),
    neg, pow (kids base, exponent), call (``a`` the function), add (``a`` the operators,
    '+' or '-', one per kid, the first '+'), mul (``a``: '*' or '/' per kid, the first '*').
    ``start:end`` is the node's text, parentheses around it included."""

    __slots__ = ("kind", "a", "kids", "start", "end")

    def __init__(self, kind, a, kids, start, end):
        self.kind, self.a, self.kids, self.start, self.end = kind, a, kids, start, end


class _Tok:
    __slots__ = ("kind", "text", "start", "end")

    def __init__(self, kind, text, start, end):
        self.kind, self.text, self.start, self.end = kind, text, start, end


class _Unexpected(Exception):
    """A token outside the grammar: diagnosed by :func:`_diagnose` with Python's ast."""

    def __init__(self, tok: _Tok):
        super().__init__(tok.text)
        self.tok = tok


_KINDS = {tokenize.NUMBER: "num", tokenize.NAME: "name", tokenize.OP: "op"}


def _tokens(src: str) -> list[_Tok] | None:
    """The tokens of ``src`` (None where Python's tokenizer gives up)."""
    starts = [0]
    for i, ch in enumerate(src):
        if ch == "\n":
            starts.append(i + 1)
    out = []
    try:
        for t in tokenize.generate_tokens(io.StringIO(src).readline):
            if t.type in (tokenize.NL, tokenize.COMMENT):
                continue
            if t.type == tokenize.ENDMARKER:
                break
            kind = _KINDS.get(t.type, "other")
            if kind == "name" and keyword.iskeyword(t.string):
                kind = "other"
            s = starts[min(t.start[0], len(starts)) - 1] + t.start[1]
            e = starts[min(t.end[0], len(starts)) - 1] + t.end[1]
            out.append(_Tok(kind, t.string, s, e))
    except (tokenize.TokenError, SyntaxError):
        return None
    while out and out[-1].kind == "other" and not out[-1].text.strip():   # final NEWLINE
        out.pop()
    return out


class _Parser:
    """Recursive descent over the tokens, with Python's precedences: sum (``+ -``), product
    (``* /``), signs, power (``**``, right-associative, binding tighter than a sign on its
    left: ``-x**2`` is ``-(x**2)``), atoms. Chains are loops (one n-ary node); recursion
    happens only into parentheses, arguments and exponents, at most ``MAX_DEPTH`` deep."""

    def __init__(self, src: str, toks: list[_Tok], names: set, allowed: list):
        self.src, self.toks, self.names, self.allowed = src, toks, names, allowed
        self.i = self.count = self.level = 0
        self.end = _Tok("end", "", len(src), len(src))

    def peek(self) -> _Tok:
        return self.toks[self.i] if self.i < len(self.toks) else self.end

    def is_op(self, *ops) -> bool:
        t = self.peek()
        return t.kind == "op" and t.text in ops

    def node(self, kind, a, kids, start, end) -> _N:
        self.count += 1
        if self.count > MAX_NODES:
            raise _Problem(f"too long: more than MAX_NODES = {MAX_NODES} nodes (numbers, names, "
                           f"signs, powers, calls and chains of + - or * /), reached at", start, end)
        return _N(kind, a, kids, start, end)

    def enter(self, tok: _Tok):
        self.level += 1
        if self.level > MAX_DEPTH:
            raise _Problem(f"nested too deeply: more than MAX_DEPTH = {MAX_DEPTH} levels of "
                           "parentheses, function arguments and exponents inside one another, at",
                           tok.start, tok.end)

    def parse(self) -> _N:
        tree = self.chain(self.product, ("+", "-"), "add")
        if self.peek() is not self.end:
            raise _Unexpected(self.peek())
        return tree

    def chain(self, operand, ops, kind) -> _N:
        first = operand()
        if not self.is_op(*ops):
            return first
        signs, kids = ["+" if kind == "add" else "*"], [first]
        while self.is_op(*ops):
            signs.append(self.peek().text)
            self.i += 1
            kids.append(operand())
        return self.node(kind, signs, kids, first.start, kids[-1].end)

    def product(self) -> _N:
        return self.chain(self.unary, ("*", "/"), "mul")

    def unary(self) -> _N:
        first = self.peek()
        signs = minus = 0
        while self.is_op("+", "-"):
            minus += self.peek().text == "-"
            signs += 1
            self.i += 1
        operand = self.power()
        if minus % 2:
            return self.node("neg", None, [operand], first.start, operand.end)
        if signs:
            operand.start = first.start
        return operand

    def power(self) -> _N:
        base = self.atom()
        if not self.is_op("**"):
            return base
        tok = self.peek()
        self.i += 1
        self.enter(tok)
        exponent = self.unary()
        self.level -= 1
        return self.node("pow", None, [base, exponent], base.start, exponent.end)

    def atom(self) -> _N:
        t = self.peek()
        if t.kind == "num":
            self.i += 1
            return self.node("num", _number(t), [], t.start, t.end)
        if t.kind == "name":
            self.i += 1
            if self.is_op("("):
                return self.call(t)
            if t.text not in self.names and t.text not in CONSTANTS:
                hint = difflib.get_close_matches(t.text, self.allowed + list(FUNCTIONS), n=1)
                more = f" (did you mean '{hint[0]}'?)" if hint else ""
                raise _Problem("unknown name", t.start, t.end,
                               f"{more}; allowed names: {', '.join(self.allowed)} and parameters "
                               "in [ground.params]")
            return self.node("name", t.text, [], t.start, t.end)
        if t.kind == "op" and t.text == "(":
            self.i += 1
            self.enter(t)
            inner = self.chain(self.product, ("+", "-"), "add")
            if not self.is_op(")"):
                raise _Unexpected(self.peek())
            inner.start, inner.end = t.start, self.peek().end
            self.i += 1
            self.level -= 1
            return inner
        raise _Unexpected(t)

    def call(self, name: _Tok) -> _N:
        if name.text not in FUNCTIONS:
            raise _Problem(f"call of a function not in the whitelist ({', '.join(sorted(FUNCTIONS))}):",
                           name.start, name.end)
        self.enter(self.peek())
        self.i += 1
        args = []
        while not self.is_op(")"):
            args.append(self.chain(self.product, ("+", "-"), "add"))
            if self.is_op(","):
                self.i += 1
            elif not self.is_op(")"):
                raise _Unexpected(self.peek())
        end = self.peek().end
        self.i += 1
        self.level -= 1
        n = FUNCTIONS[name.text]
        if len(args) != n:
            raise _Problem(f"{name.text} takes {n} argument(s):", name.start, end)
        if name.text == "heightmap" and [(a.kind, a.a) for a in args] != [("name", "x"), ("name", "y")]:
            raise _Problem("heightmap takes exactly the arguments (x, y) (move or scale the "
                           "terrain with ground.origin and ground.size):", name.start, end)
        return self.node("call", name.text, args, name.start, end)


def _number(t: _Tok):
    try:
        v = ast.literal_eval(t.text)
    except (ValueError, SyntaxError):          # e.g. more than 4300 digits
        raise _Problem("number too long:", t.start, t.end) from None
    if isinstance(v, complex):
        raise _Problem("only real numbers are allowed, not", t.start, t.end)
    try:
        f = float(v)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise _Problem("number is not finite in float64 (beyond +-1.8e308, it is inf):",
                       t.start, t.end)
    return v


def _diagnose(src: str, tok: _Tok | None, names: set, allowed: list) -> _Problem:
    """Why Python's grammar or the whitelist refuses ``src`` (the parser stopped at ``tok``)."""
    try:
        tree = ast.parse(src, mode="eval")
    except SyntaxError as exc:
        return _Problem(f"syntax error at column {exc.offset}: {exc.msg}")
    except (RecursionError, MemoryError, ValueError):
        tree = None
    stack = [tree.body] if tree is not None else []
    off = _offsets(src)
    while stack:                                # the whitelist, node by node, in text order
        node = stack.pop()
        span = (off(node.lineno, node.col_offset), off(node.end_lineno, node.end_col_offset))
        kids = []
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                return _Problem("only numbers are allowed as constants, not", *span)
        elif isinstance(node, ast.Name):
            if node.id not in names and node.id not in CONSTANTS:
                return _Problem("unknown name", *span)
        elif isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            kids = [node.left, node.right]
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            kids = [node.operand]
        elif isinstance(node, ast.Call):
            f = node.func
            if not isinstance(f, ast.Name) or f.id not in FUNCTIONS:
                return _Problem(f"call of a function not in the whitelist ({', '.join(sorted(FUNCTIONS))}):",
                                off(f.lineno, f.col_offset), off(f.end_lineno, f.end_col_offset))
            if node.keywords:
                return _Problem("keyword arguments are not allowed:", *span)
            kids = list(node.args)
        else:
            return _Problem(f"{type(node).__name__} is not allowed:", *span)
        stack.extend(reversed(kids))
    if tok is None:
        return _Problem("cannot be read (Python's tokenizer fails on it)")
    if tok.kind == "end":
        return _Problem("unexpected end of the expression")
    return _Problem("unexpected", tok.start, tok.end)


def _offsets(src: str):
    starts = [0] + [i + 1 for i, ch in enumerate(src) if ch == "\n"]
    raw = src.encode()

    def off(line, col):             # ast's columns are UTF-8 byte offsets within the line
        s = starts[line - 1]
        b = len(src[:s].encode())
        return len(raw[b:b + col].decode(errors="ignore")) + s
    return off
