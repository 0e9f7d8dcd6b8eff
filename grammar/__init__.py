"""The `.bp` grammar (bp.lark) and its LALR parser."""

from .parser import grammar_text, parse_tree, parser

__all__ = ["grammar_text", "parse_tree", "parser"]
