"""Writing one benchmark's section into a shared Markdown page (docs/performance.md)."""
from pathlib import Path


def write_section(path: Path, section: str) -> None:
    """Put ``section`` (starting with its ``## `` title line) into the Markdown file ``path``: in
    place of an existing section of that title (up to the next ``## `` heading), else at the end."""
    path = Path(path)
    title = section.splitlines()[0]
    lines = path.read_text().splitlines() if path.exists() else []
    start = next((i for i, ln in enumerate(lines) if ln == title), None)
    if start is None:
        lines += [''] if lines else []
        start = end = len(lines)
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith('## ')),
                   len(lines))
    new = lines[:start] + section.rstrip('\n').splitlines() + [''] + lines[end:]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text('\n'.join(new).rstrip('\n') + '\n')
