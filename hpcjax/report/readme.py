"""The README's generated blocks: `<!-- generated: PATH -->` ... `<!-- end generated -->`, each
the text of the file PATH that a report command wrote, so that no number in it is typed by hand
(the tests hold each block equal to its file)."""
from __future__ import annotations

from pathlib import Path

END = "<!-- end generated -->"


def block(key: str, text: str) -> str:
    return f"<!-- generated: {key} -->\n{text}{END}"


def fill(text: str, key: str, content: str) -> str:
    """text with the block named key replaced by content; ValueError when it has none."""
    head = f"<!-- generated: {key} -->\n"
    i = text.find(head)
    if i < 0:
        raise ValueError(f"README has no block {head.strip()}")
    j = text.index(END, i)
    return text[:i] + block(key, content) + text[j + len(END):]


def fill_file(readme: Path, key: str, content: str) -> None:
    from hpcjax import io

    io.atomic_write_text(readme, fill(Path(readme).read_text(), key, content))


def write_study(out: Path, stem: str, data: dict, blocks: dict, readme: str | Path | None) -> None:
    """A study report's files: out/<stem>_study.json and out/<stem>_<block>.md, each block also
    refreshed in the README (when given and present) under the key of its file."""
    from hpcjax import io

    io.atomic_write_json(out / f"{stem}_study.json", data)
    for name, md in blocks.items():
        io.atomic_write_text(out / f"{stem}_{name}.md", md)
        if readme and Path(readme).is_file():
            fill_file(Path(readme), f"{out.as_posix()}/{stem}_{name}.md", md)


def read_block(text: str, key: str) -> str:
    head = f"<!-- generated: {key} -->\n"
    i = text.index(head) + len(head)
    return text[i:text.index(END, i)]
