"""Line lengths for ``tools/restructure_verifier.py``: the docstring, comment and string lines that longer
module paths pushed over the limit, broken at a space without changing the program."""

from __future__ import annotations

import ast
import io
import re
import tokenize

MAX_LINE = 120


def _break_at(line: str, limit: int) -> int:
    """Where to break ``line`` (a space at most ``limit`` in, outside a ````code```` span), or -1."""
    spaces = [i for i, c in enumerate(line[:limit + 1]) if c == " " and line[:i].strip()]
    outside = [i for i in spaces if line[:i].count("``") % 2 == 0]
    return (outside or spaces or [-1])[-1]


def _split_string(line: str, start: int, indent: str) -> list[str]:
    """``line`` with its string literal at ``start`` cut in two at a space (implicit concatenation, inside
    brackets), the rest on a new line four further in; ``[line]`` where no space fits."""
    quote = line[start] if line[start] in "'\"" else line[start + 1]
    end = line.find(quote, start + 2)
    cut = line.rfind(" ", start + 2, min(end, MAX_LINE - 1))
    if cut < 0:
        return [line]
    prefix = line[start] if line[start] != quote else ""
    return [line[: cut + 1] + quote, indent + "    " + prefix + quote + line[cut + 1:]]


def reflow(text: str) -> str:
    """``text`` (Python) with its docstring and comment lines over ``MAX_LINE`` broken at a space, the rest
    of each on a new line at the same indentation (a bullet's continuation two further in)."""
    try:
        tree = ast.parse(text)
    except SyntaxError:
        return text
    docs: dict[int, int] = {}  # line number -> the docstring's first line
    for node in ast.walk(tree):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            for i in range(node.lineno, (node.end_lineno or node.lineno) + 1):
                docs[i] = node.lineno
    trailing: dict[int, int] = {}  # line number -> column of a comment after code
    strings: dict[int, int] = {}  # line number -> column of its last string literal in brackets
    depth = 0
    try:
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.COMMENT and tok.line[: tok.start[1]].strip():
                trailing[tok.start[0]] = tok.start[1]
            elif tok.type == tokenize.OP:
                depth += {"(": 1, "[": 1, "{": 1, ")": -1, "]": -1, "}": -1}.get(tok.string, 0)
            elif (tok.type == tokenize.STRING and depth > 0 and tok.start[0] == tok.end[0]
                  and tok.start[1] < MAX_LINE - 10 and re.fullmatch(r"[rRbBuU]?(['\"]).*\1", tok.string)):
                strings[tok.start[0]] = tok.start[1]  # the last plain one-line literal in brackets
    except (tokenize.TokenError, SyntaxError):
        return text
    lines = text.split("\n")
    for i in range(len(lines) - 1, -1, -1):
        line, number = lines[i], i + 1
        if len(line) <= MAX_LINE:
            continue
        stripped = line.lstrip()
        indent = line[: len(line) - len(stripped)]
        if number in trailing and not re.search(r"noqa|type:|pragma", line[trailing[number]:]):
            comment, code = line[trailing[number]:], line[: trailing[number]].rstrip()
            lines[i: i + 1] = reflow(indent + comment).split("\n") + [code]  # the comment above its line
            continue
        if number in strings and number not in docs:
            lines[i: i + 1] = _split_string(line, strings[number], indent)
            continue
        if number in docs:
            lead = indent
            body = stripped.lstrip('rRbBuU"\'') if docs[number] == number else stripped
        elif stripped.startswith("#"):
            lead = indent + "# "
            body = stripped.lstrip("#").lstrip()
        else:
            continue
        bullet = re.match(r"([*-]|\d+\.) ", body)
        cont = lead + " " * (len(bullet.group(0)) if bullet else 0)
        pieces = []
        while len(line) > MAX_LINE:
            cut = _break_at(line, MAX_LINE)
            if cut <= len(cont):
                break
            pieces.append(line[:cut].rstrip())
            line = cont + line[cut + 1:].lstrip()
        lines[i: i + 1] = [*pieces, line]
    return "\n".join(lines)
