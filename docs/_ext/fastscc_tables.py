"""Sphinx directives that build reference tables from the code itself.

The pages on configuration keys and file formats must match the code; these directives read
it at build time, so a key or keyword added to the code shows up in the docs:

- ``.. fastscc-config-keys:: dotted.Class``: one row per dataclass field, with its default
  and the description (unit, range) from the class's numpydoc ``Parameters`` section;
- ``.. fastscc-fits-header::``: the gain-map FITS header keywords and their comments
  (:data:`fastscc_ctrl.gainmap._HEADER`);
- ``.. fastscc-module-doc:: dotted.module``: a module's docstring, parsed as text of the page;
- ``.. fastscc-cli-help::``: the ``--help`` text of ``fastscc-ctrl`` and of every sub-command;
- ``.. fastscc-public-api::``: the names ``import fastscc_ctrl`` exports, linked to where they
  are defined.

It also reads the docstrings' plain-text formulas as text: the package writes maths as in
its comments (``|H_rej|^2``, ``I_-``, ``(n_frames, *shape)``), which reStructuredText would
take for substitutions, link targets and emphasis. :func:`escape_plain_maths` escapes those
characters outside literals, roles, literal blocks and doctests before numpydoc parses the
docstring.
"""

import dataclasses
import importlib
import inspect
import re

from docutils import nodes
from docutils.statemachine import StringList
from numpydoc.docscrape import ClassDoc
from sphinx.util.docutils import SphinxDirective

__all__ = ["setup", "escape_plain_maths"]

# ``literal``, :role:`target` (with an optional ~), `interpreted`, and *emphasis* / **strong**
_KEEP = re.compile(r"``.+?``|:[\w:+-]+:`[^`]*`|`[^`]+`_?|\*\*[^\s*][^*]*?\*\*|(?<![\w*\\])\*[^\s*][^*]*?(?<![\s\\])\*(?![\w*])")
_TARGET = re.compile(r"(?<=\w)_(?![\w])")  # I_-, u_ : not link targets


def _escape_text(text):
    out, pos = [], 0
    for m in _KEEP.finditer(text):
        out.append(_escape_plain(text[pos:m.start()]))
        out.append(m.group(0))
        pos = m.end()
    out.append(_escape_plain(text[pos:]))
    return "".join(out)


def _escape_plain(text):
    text = text.replace("\\", "\\\\").replace("|", "\\|").replace("*", "\\*")
    return _TARGET.sub(r"\\_", text)


def escape_plain_maths(app, what, name, obj, options, lines):
    """Escape ``|``, ``*`` and a trailing ``_`` of plain-text formulas in a docstring, in place.

    Parameters
    ----------
    app : sphinx.application.Sphinx
        The application.
    what, name : str
        Kind and name of the object.
    obj : object
        The object.
    options : dict
        The autodoc directive's options.
    lines : list of str
        The docstring's lines, changed in place.
    """
    block_indent = None
    for i, line in enumerate(lines):
        indent = len(line) - len(line.lstrip())
        if block_indent is not None:
            if not line.strip() or indent > block_indent:
                continue  # inside a literal block
            block_indent = None
        stripped = line.strip()
        if stripped.startswith(">>>") or stripped.startswith("..."):
            continue
        bullet = re.match(r"\s*[*-] ", line)  # a list item's marker stays
        head = bullet.group(0) if bullet else ""
        lines[i] = head + _escape_text(line[len(head):])
        if stripped.endswith("::"):
            block_indent = indent



def _import(dotted):
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _cell(text):
    return " ".join(str(text).split()) or " "


def _default(field):
    if field.default is not dataclasses.MISSING:
        value = field.default
    elif field.default_factory is not dataclasses.MISSING:
        value = field.default_factory()
        if dataclasses.is_dataclass(value):
            return f"a default {type(value).__name__}"
    else:
        return "required"
    return f"``{value!r}``" if not isinstance(value, str) or value else '``""``'


class _Table(SphinxDirective):
    def _render(self, header, rows, widths):
        lines = [".. list-table::", "   :header-rows: 1", f"   :widths: {' '.join(map(str, widths))}", ""]
        for row in [header] + rows:
            lines.append(f"   * - {_cell(row[0])}")
            lines += [f"     - {_cell(c)}" for c in row[1:]]
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source="fastscc_tables"), self.content_offset, node)
        return node.children


class ConfigKeys(_Table):
    """Table of the TOML keys of a configuration dataclass."""

    required_arguments = 1

    def run(self):
        cls = _import(self.arguments[0])
        doc = {name: (kind, " ".join(desc)) for p in ClassDoc(cls, config={})["Parameters"]
               for name, kind, desc in [(p.name, p.type, p.desc)] for name in [n.strip() for n in name.split(",")]}
        rows = []
        for f in dataclasses.fields(cls):
            kind, desc = doc.get(f.name, ("", "(undocumented)"))
            rows.append([f"``{f.name}``", _escape_text(kind), _default(f), _escape_text(desc)])
        return self._render(["key", "type", "default", "meaning, unit and accepted range"], rows, [16, 10, 14, 60])


class FitsHeader(_Table):
    """Table of the gain-map FITS header keywords."""

    def run(self):
        gainmap = importlib.import_module("fastscc_ctrl.gainmap")
        rows = [[f"``{kw}``", f"``{attr}``", gainmap._COMMENTS.get(kw, "")] for attr, kw in gainmap._HEADER.items()]
        return self._render(["keyword", "GainMap.meta key", "meaning"], rows, [15, 25, 60])


class ModuleDoc(SphinxDirective):
    """A module's docstring, parsed in place."""

    required_arguments = 1

    def run(self):
        lines = (inspect.getdoc(importlib.import_module(self.arguments[0])) or "").splitlines()
        escape_plain_maths(None, "module", self.arguments[0], None, {}, lines)
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source=self.arguments[0]), self.content_offset, node)
        return node.children


class PublicApi(_Table):
    """Table of ``fastscc_ctrl.__all__``: name, where it is defined, first docstring line."""

    def run(self):
        package = importlib.import_module("fastscc_ctrl")
        rows = []
        for name in package.__all__:
            obj = getattr(package, name)
            if not (inspect.isclass(obj) or inspect.isfunction(obj)):
                continue
            target = f"{obj.__module__}.{obj.__qualname__}"
            role = "class" if inspect.isclass(obj) else "func"
            summary = (inspect.getdoc(obj) or "").split("\n")[0]
            rows.append([f"``fastscc_ctrl.{name}``", f":{role}:`{target}`", _escape_text(summary)])
        return self._render(["name", "defined as", "summary"], rows, [25, 35, 40])


class CliHelp(SphinxDirective):
    """The help texts of the console script, as the program prints them."""

    def run(self):
        import argparse
        import os

        from fastscc_ctrl.cli import build_parser

        os.environ["COLUMNS"] = "100"  # argparse wraps at the terminal width
        parser = build_parser()
        out = [nodes.literal_block(text=parser.format_help(), language="text")]
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for name, p in sub.choices.items():
            out.append(nodes.rubric(text=f"fastscc-ctrl {name}"))
            out.append(nodes.literal_block(text=p.format_help(), language="text"))
        return out


def setup(app):
    """Register the directives.

    Parameters
    ----------
    app : sphinx.application.Sphinx
        The application.

    Returns
    -------
    dict
        Extension metadata.
    """
    app.add_directive("fastscc-config-keys", ConfigKeys)
    app.add_directive("fastscc-fits-header", FitsHeader)
    app.add_directive("fastscc-module-doc", ModuleDoc)
    app.add_directive("fastscc-cli-help", CliHelp)
    app.add_directive("fastscc-public-api", PublicApi)
    app.connect("autodoc-process-docstring", escape_plain_maths, priority=100)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
