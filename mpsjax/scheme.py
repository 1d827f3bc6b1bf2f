"""Schemes by name: the paper's abbreviations composed into one method (Table 1)."""
from __future__ import annotations

import dataclasses

_TOKENS = {
    "HS": "higher-order source term (eq. 9/14)",
    "ECS": "error-compensating source parts (eq. 11; needs HS)",
    "IL": "standard Laplacian in the PPE (eq. 6)",
    "HL": "higher-order Laplacian in the PPE (eq. 10/13)",
    "GM": "gradient with minimum pressure (eq. 8)",
    "GC": "gradient with correction matrix (eq. 12/15)",
    "OK": "original kernel (eq. 3)",
    "BK": "cubic B-spline kernel (eq. 16)",
    "AC": "anti-clustering artificial viscosity (eqs. 17-18)",
}
_GROUPS = (("IL", "HL"), ("GM", "GC"), ("OK", "BK"))

CASES = {
    1: "MPS-HS-HL-ECS-GC-OK",
    2: "MPS-HS-HL-ECS-GC-BK",
    3: "MPS-IL-GM-BK",
    4: "MPS-HS-HL-ECS-GC-BK-AC",
    5: "MPS-HS-HL-ECS-GC-OK-AC",
}


class SchemeError(ValueError):
    pass


@dataclasses.dataclass(frozen=True)
class Scheme:
    """Which model the MPS step uses for each part.

    laplacian: 'il' (eq. 6) | 'hl' (eq. 10/13);  source: 'standard' (eq. 7) | 'hs' (eq. 9/14) |
    'ecs' (eq. 11, on top of HS);  gradient: 'standard' (eq. 4) | 'gm' (eq. 8) | 'gc' (eq. 12/15);
    kernel: 'OK' (eq. 3) | 'BK' (eq. 16);  anticlustering: eqs. 17-18 on or off.
    """

    laplacian: str = "il"
    source: str = "standard"
    gradient: str = "standard"
    kernel: str = "OK"
    anticlustering: bool = False

    @classmethod
    def from_name(cls, name: str) -> "Scheme":
        """Parse e.g. 'MPS-HS-HL-ECS-GC-BK-AC' (order free after 'MPS'; omitted parts take the
        standard model: IL, eq. 7, eq. 4, OK, no AC).  Also accepts 'case1' ... 'case5'."""
        if not isinstance(name, str) or not name.strip():
            raise SchemeError("scheme: expected a name such as 'MPS-HS-HL-ECS-GC-BK-AC'")
        key = name.strip()
        if key.lower().startswith("case") and key[4:].strip().isdigit():
            num = int(key[4:])
            if num not in CASES:
                raise SchemeError(f"scheme: there is no Table-1 case {num} (cases 1-5)")
            key = CASES[num]
        parts = [t.strip().upper() for t in key.split("-")]
        if parts[0] != "MPS":
            raise SchemeError(f"scheme: {name!r} must start with 'MPS-' (e.g. 'MPS-IL-GM-BK')")
        toks = parts[1:]
        for t in toks:
            if t not in _TOKENS:
                known = ", ".join(_TOKENS)
                raise SchemeError(f"scheme: unknown part {t!r} in {name!r} (known: {known})")
        dup = sorted({t for t in toks if toks.count(t) > 1})
        if dup:
            raise SchemeError(f"scheme: {name!r} repeats {', '.join(dup)}")
        for group in _GROUPS:
            both = [t for t in group if t in toks]
            if len(both) > 1:
                raise SchemeError(f"scheme: {name!r} is contradictory: {' and '.join(both)} "
                                  "are alternatives")
        if "ECS" in toks and "HS" not in toks:
            raise SchemeError(f"scheme: {name!r} uses ECS without HS (eq. 11 extends the HS source)")
        return cls(
            laplacian="hl" if "HL" in toks else "il",
            source="ecs" if "ECS" in toks else ("hs" if "HS" in toks else "standard"),
            gradient="gc" if "GC" in toks else ("gm" if "GM" in toks else "standard"),
            kernel="BK" if "BK" in toks else "OK",
            anticlustering="AC" in toks,
        )

    @classmethod
    def case(cls, number: int) -> "Scheme":
        """The scheme of Table 1, case ``number`` (1-5)."""
        return cls.from_name(f"case{number}")

    @property
    def name(self) -> str:
        """Canonical name, in the paper's order (HS, HL|IL, ECS, GC|GM, OK|BK, AC)."""
        t = ["MPS"]
        if self.source in ("hs", "ecs"):
            t.append("HS")
        t.append("HL" if self.laplacian == "hl" else "IL")
        if self.source == "ecs":
            t.append("ECS")
        if self.gradient != "standard":
            t.append(self.gradient.upper())
        t.append(self.kernel)
        if self.anticlustering:
            t.append("AC")
        return "-".join(t)

    def __str__(self) -> str:
        return self.name
