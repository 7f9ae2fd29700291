"""``qafttc-mav keygen``: a MAVLink 2 signing key."""

from __future__ import annotations

def cmd_keygen(args) -> int:
    from ..mavlink.signing import keygen
    path = keygen(args.path, args.passphrase)
    how = "from the passphrase (MAVProxy: signing key TEXT)" if args.passphrase else "at random"
    print(f"wrote a 32-byte signing key {how} to {path} (mode 0600); use it with "
          f"--signing-key {path}")
    return 0


def add_parser(sub) -> None:
    k = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (hex, mode 0600)")
    k.add_argument("path", metavar="FILE", help="where to write it (must not exist)")
    k.add_argument("--passphrase", metavar="TEXT", help="derive the key as SHA-256(TEXT), as "
                   "MAVProxy's `signing setup/key TEXT` does (default: 32 random bytes)")
    k.set_defaults(func=cmd_keygen)
