"""Replacing a generated block of a markdown file: the lines between `<!-- TAG -->` and
`<!-- /TAG -->` (docs/results.md's tables)."""


def splice(path, tag, text):
    start, end = "<!-- %s -->" % tag, "<!-- /%s -->" % tag
    with open(path) as fh:
        doc = fh.read()
    i, j = doc.find(start), doc.find(end)
    if i < 0 or j < i:
        raise SystemExit("%s has no %s ... %s block" % (path, start, end))
    with open(path, "w") as fh:
        fh.write(doc[: i + len(start)] + "\n" + text + "\n" + doc[j:])
