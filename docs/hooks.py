"""MkDocs hook: the CLI and artifact reference pages are generated on every build (`handover_cli.dev.reference`),
never written by hand nor kept in the source tree."""

from mkdocs.structure.files import File

from handover_cli.dev.reference import PAGES


def on_files(files, config):
    for path, render in PAGES.items():
        files.append(File.generated(config, path, content=render()))
    return files
