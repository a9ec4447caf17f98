"""Memoise two pure steps of Taichi 1.7's Python frontend (compile-time only).

Taichi turns a kernel's Python AST into its IR on every process start, even when the
offline cache then skips LLVM. For the fused kernel about half of that time went to
two functions that recompute the same strings over and over, because every call of a
``@ti.func`` is inlined with a fresh parse of its source:

- ``ASTTransformerContext.get_pos_info(node)`` formats the source position of every
  AST node visited (file, line, the line's text and a ``^^^`` marker, word-wrapped) for
  error messages and debug info: ~35,000 calls per compile of the fused kernel.
- ``getsourcelines(func)`` and the ``textwrap.fill`` of each line, per inlined call.

Both are pure functions of the source text, so their results are cached under a key
that contains that text; the strings Taichi gets are the same as without the cache
(the same debug info, the same error messages, the same offline-cache keys). Applied by
:func:`taichi_vehicle.init` only when Taichi is 1.7.x and the patched functions look
as expected; otherwise nothing is changed.
"""

import textwrap

_APPLIED = False
original_get_pos_info = None      # Taichi's own, kept for tests


def apply() -> bool:
    """Install the caches; return whether they are in place."""
    global _APPLIED, original_get_pos_info
    if _APPLIED:
        return True
    try:
        import taichi as ti
        from taichi.lang import kernel_impl
        from taichi.lang.ast import ast_transformer_utils as atu
    except ImportError:
        return False
    if tuple(ti.__version__)[:2] != (1, 7) or not hasattr(atu.ASTTransformerContext, "get_pos_info") \
            or not callable(getattr(kernel_impl, "getsourcelines", None)):
        return False

    ctx_cls = atu.ASTTransformerContext
    original_pos_info = ctx_cls.get_pos_info
    pos_cache: dict = {}

    def get_pos_info(self, node):
        lo = node.lineno
        hi = getattr(node, "end_lineno", lo) or lo
        body = getattr(node, "body", None)
        first = body[0].lineno if isinstance(body, list) and body else None
        key = (self.file, self.lineno_offset, self.func.func.__name__, self.indent,
               type(node).__name__, lo, hi, node.col_offset, node.end_col_offset, first,
               tuple(self.src[lo - 1:max(hi, lo)]))
        info = pos_cache.get(key)
        if info is None:
            info = pos_cache[key] = original_pos_info(self, node)
        return info

    original_lines = kernel_impl.getsourcelines
    lines_cache: dict = {}

    def getsourcelines(obj):
        # keyed on the code object: same function, same source for this process
        code = getattr(obj, "__code__", None)
        if code is None:
            return original_lines(obj)
        key = (code, code.co_filename, code.co_firstlineno)
        hit = lines_cache.get(key)
        if hit is None:
            src, start = original_lines(obj)
            hit = lines_cache[key] = (tuple(src), start)
        return list(hit[0]), hit[1]

    fill_cache: dict = {}

    class _Textwrap:
        """``textwrap`` as ``kernel_impl`` sees it, ``fill`` memoised (it fills every
        source line of every inlined function, always with the same arguments)."""

        def __getattr__(self, name):
            return getattr(textwrap, name)

        @staticmethod
        def fill(text, **kwargs):
            key = (text, tuple(sorted(kwargs.items())))
            out = fill_cache.get(key)
            if out is None:
                out = fill_cache[key] = textwrap.fill(text, **kwargs)
            return out

    original_get_pos_info = original_pos_info
    ctx_cls.get_pos_info = get_pos_info
    kernel_impl.getsourcelines = getsourcelines
    if getattr(kernel_impl, "textwrap", None) is textwrap:
        kernel_impl.textwrap = _Textwrap()
    _APPLIED = True
    return True
