"""`jaxpoke cache`: what jaxpoke keeps under its cache root, and clearing it."""

from __future__ import annotations

import json

from jaxpoke.cache import cache_dir, cache_usage, clear_cache
from jaxpoke.cli_status import OK, InputError


def add_parser(sub) -> None:
  p = sub.add_parser("cache", help="show (or --clear) what jaxpoke keeps in its cache root")
  p.add_argument("--clear", action="store_true",
                 help="delete the compiled programs, slide tables, IK tables and JAX cache "
                 "kept there (each is rebuilt when next needed)")
  p.add_argument("--json", action="store_true", help="print JSON")
  p.set_defaults(run=run)


def run(args) -> int:
  root = cache_dir()
  if root.exists() and not root.is_dir():
    raise InputError(f"the cache root {root} is a file, not a folder; point JAXPOKE_CACHE_DIR "
                     "at a folder (or unset it for the platform's cache folder)")
  usage = clear_cache(root) if args.clear else cache_usage(root)
  freed = sum(u["bytes"] for u in usage.values()) if args.clear else 0
  if args.json:
    print(json.dumps(dict(status="ok", root=str(root), folders=usage, cleared=args.clear,
                          freed_bytes=freed), indent=2))
    return OK
  print(f"jaxpoke cache root: {root}")
  for name, u in usage.items():
    print(f"  {name + '/':14s} {u['files']:6d} files  {u['bytes'] / 1e6:9.1f} MB")
  if args.clear:
    print(f"cleared: {freed / 1e6:.1f} MB freed")
  return OK
