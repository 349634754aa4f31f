"""Human-readable summaries (rich tables on stderr)."""

from __future__ import annotations

from rich.table import Table

from slotctl.console import err


def _bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def print_dataset_summary(s: dict) -> None:
    t = Table(title=f"dataset {s['path']}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    state = "complete" if s["complete"] else "in progress / interrupted (resume with --resume)"
    rows = [
        ("format", f"{s['format']} v{s['format_version']} ({state})"),
        ("episodes", f"{s['episodes']} of {s['episodes_total']} planned" + (f", shard {s['shard']}" if s.get("shard") not in (None, "0/1") else "")),
        ("frames / pushes", f"{s['frames']} / {s['pushes']}"),
        ("splits", ", ".join(f"{k} {v}" for k, v in s["splits"].items())),
        ("objects", f"{s['object_set']}: " + ", ".join(f"{k}={v}" for k, v in s["objects"].items())),
        ("camera / size", f"{s['camera']}, {s['image_size']}x{s['image_size']}"),
        ("seed / directed", f"{s['seed']} / {s['directed']}"),
        ("versions", ", ".join(f"{k} {v}" for k, v in (s.get("versions") or {}).items())),
        ("size on disk", _bytes(s["size_bytes"])),
    ]
    if "check" in s:
        rows.append(("check", "[green]ok[/]" if s["check"]["ok"] else f"[red]{len(s['check']['problems'])} problem(s)[/]"))
    for k, v in rows:
        t.add_row(k, v)
    err.print(t)


def print_eval(r: dict) -> None:
    t = Table(title=f"evaluate {r['checkpoint']} on {r['data']} ({r['split']}, {r['n_images']} images)",
              title_justify="left")
    for col in ("model", "MSE (x1e-2)", "LPIPS (x1e-2)", "mIoU %", "consistent mIoU %"):
        t.add_column(col, justify="right")
    lp = "n/a" if r["lpips"] is None else f"{100 * r['lpips']:.2f}"
    name = "SlotTransport" if r.get("transport", True) else "SlotAttention"
    t.add_row(name, f"{100 * r['mse']:.3f}", lp, f"{100 * r['miou']:.1f}", f"{100 * r['miou_consistent']:.1f}")
    err.print(t)
    if r.get("lpips_error"):
        err.print(f"[yellow]note:[/] {r['lpips_error']}")
    if r.get("picture"):
        err.print(f"slot masks beside ground truth: {r['picture']}")


def print_checkpoint(s: dict) -> None:
    t = Table(title=f"checkpoint {s['path']}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    ds = s.get("dataset") or {}
    rows = [("kind", f"{s['kind']} (schema v{s['schema_version']}, slotctl {s['slotctl_version']})"),
            ("step", str(s["step"])), ("parameters", f"{s['parameters']:,}"), ("fingerprint", s["fingerprint"]),
            ("model", ", ".join(f"{k}={v}" for k, v in (s.get("model") or {}).items())),
            ("dataset", f"{ds.get('path')} (fingerprint {ds.get('fingerprint')})"),
            ("metrics", ", ".join(f"{k}={v}" for k, v in (s.get("metrics") or {}).items())),
            ("size on disk", _bytes(s["size_bytes"]))]
    for k, v in rows:
        t.add_row(k, v)
    err.print(t)
