"""Deployed model size by Larq's rule (and, re-exported, the bit-packed, pickle-free model file).

Size (docs/architecture.md, "Model size"): 1 bit per binarized weight (k bits for k-bit
weights), 32 bits for every other number the deployed descriptor model needs:
stem, full-precision downsampling convs, weight scales, BatchNorm as 2 numbers
per channel after folding (a = gamma/sqrt(var+eps), b = beta - mean a), the
aggregator. The training-only ``classifier`` is excluded and reported apart.
MiB = bits / 8 / 2^20.

The packed, pickle-free model file: :mod:`vprsearch.vpr.packed` (re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import nn

from .stored import GROUPS, _entries, _is_classifier

__all__ = ["SizeRow", "SizeReport", "model_size"]


@dataclass
class SizeRow:
    group: str
    name: str
    numel: int
    bits_per_value: int
    bits: int


@dataclass
class SizeReport:
    """Deployed size; ``rows`` one per stored tensor (classifier excluded)."""

    total_bits: int
    mib: float
    classifier_bits: int
    fp32_equivalent_mib: float  # the same numbers, all at 32 bits, no scales
    rows: list[SizeRow] = field(default_factory=list)

    @property
    def classifier_mib(self) -> float:
        return self.classifier_bits / 8 / 2**20

    def by_group(self) -> dict[str, int]:
        """Bits per group, in ``GROUPS`` order (empty groups left out)."""
        out = {g: 0 for g in GROUPS}
        for r in self.rows:
            out[r.group] += r.bits
        return {g: b for g, b in out.items() if b}

    def table(self) -> str:
        lines = [f"{'group':<30}{'numbers':>12}{'bits':>14}{'MiB':>10}"]
        for g, bits in self.by_group().items():
            n = sum(r.numel for r in self.rows if r.group == g)
            lines.append(f"{g:<30}{n:>12,}{bits:>14,}{bits / 8 / 2**20:>10.3f}")
        lines.append(f"{'total (deployed)':<30}{'':>12}{self.total_bits:>14,}{self.mib:>10.3f}")
        lines.append(f"{'fp32 equivalent':<30}{'':>12}{'':>14}{self.fp32_equivalent_mib:>10.3f}")
        lines.append(
            f"{'classifier (training only)':<30}{'':>12}{self.classifier_bits:>14,}{self.classifier_mib:>10.3f}"
        )
        return "\n".join(lines)


def model_size(model: nn.Module) -> SizeReport:
    """Deployed size of ``model`` by Larq's rule (see module docstring)."""
    rows = [SizeRow(e.group, e.name, e.value.numel(), e.bits, e.value.numel() * e.bits) for e in _entries(model)]
    total = sum(r.bits for r in rows)
    fp32 = sum(r.numel for r in rows if not r.name.endswith("weight_scale")) * 32
    cls_bits = 32 * sum(p.numel() for n, p in model.named_parameters() if _is_classifier(n))
    return SizeReport(total, total / 8 / 2**20, cls_bits, fp32 / 8 / 2**20, rows)
