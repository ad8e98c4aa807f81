r"""One verdict on a bag, for every reader: intact, cut short, or damaged, and why.

``afm-bag check``, ``read_run`` (so ``afm-compare``, ``afm-scan --bag`` and every tool that
reads a run) and the ``replay`` node all judge a bag by :func:`judge`, so they say the same
of it:

* **damaged**: a part of the ``.mcap`` fails its CRC or frames no record
  (:class:`~afm_msgs_py.bag.verify.Damage`, messages lost or not: a damaged summary or
  data section loses none, but something in the file is not what was written), the
  folder's ``metadata.yaml`` is missing, unreadable or disagrees with the ``.mcap``, or a
  cut-short file holds fewer messages of a topic than its ``metadata.yaml`` lists
  (truncated).  Every reader refuses it with exit status 1 and one line, unless
  ``--allow-damaged``, which reads around the damage and lists each finding;
* **cut short**: no footer (a recorder killed, a file cut in its summary): every
  message up to the last complete record is read, with a note; ``afm-bag check`` fails
  it (exit 1) and ``afm-bag reindex`` makes it complete;
* **not verified**: parts whose writer left their CRC at 0 (reported; ``afm-bag check``
  fails them unless ``--allow-missing-crc``).

Examples
--------
>>> import tempfile, pathlib
>>> from afm_msgs_py.bag import BagWriter
>>> tmp = tempfile.TemporaryDirectory()
>>> folder = pathlib.Path(tmp.name) / 'b'
>>> with BagWriter(folder) as bag:
...     bag.add_topic('/t', 'std_msgs/msg/String')
...     bag.write('/t', b'\\x00\\x01\\x00\\x00\\x02\\x00\\x00\\x00a\\x00', 1)
>>> v = judge(BagReader(folder))
>>> v.damaged, v.cut_short, v.findings()
(False, None, [])
>>> (folder / 'metadata.yaml').unlink()
>>> judge(BagReader(folder)).findings()  # doctest: +ELLIPSIS
['DAMAGED metadata.yaml ...']
>>> tmp.cleanup()
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional

from afm_msgs_py.bag.reader import BagReader
from afm_msgs_py.bag.verify import Damage

__all__ = ['BagVerdict', 'judge', 'listed_counts']


@dataclass
class BagVerdict:
    """What :func:`judge` found in one bag; see the module docstring for the three kinds."""

    path: str
    damage: List[Damage] = field(default_factory=list)
    metadata: Optional[str] = None           # why metadata.yaml fails rosbag2
    truncated: List[str] = field(default_factory=list)
    cut_short: Optional[str] = None          # why the file is not complete
    missing_crcs: List[str] = field(default_factory=list)
    origin_ns: int = 0

    @property
    def damaged(self) -> bool:
        """Whether any reader refuses the bag without ``--allow-damaged``."""
        return bool(self.damage or self.metadata or self.truncated)

    def findings(self, describe: Optional[Callable[[Damage], str]] = None) -> List[str]:
        """Return one line per damaged part (``DAMAGED ...``), in file order.

        ``describe`` words a :class:`Damage` (default: on the bag's log time); a run
        reader words it on the run's simulated time.
        """
        words = describe or (lambda d: d.describe(self.origin_ns))
        out = [f'DAMAGED {words(d)}' for d in self.damage]
        if self.metadata:
            out.append(f'DAMAGED {self.metadata} (afm-bag reindex rewrites it from the '
                       '.mcap)')
        out += [f'DAMAGED {line}' for line in self.truncated]
        return out

    def refusal(self, describe: Optional[Callable[[Damage], str]] = None,
                option: str = '--allow-damaged') -> str:
        """Return the one line a reader refuses a damaged bag with (``option`` lifts it)."""
        lines = self.findings(describe)
        more = f' (and {len(lines) - 1} more damaged part(s))' if len(lines) > 1 else ''
        first = lines[0][len('DAMAGED '):] if lines else 'no damage'
        return f'bag {self.path} is damaged: {first}{more}; {option} reads around it'


def listed_counts(reader: BagReader) -> Dict[str, int]:
    """Return the messages per topic that a bag's ``metadata.yaml`` lists (none if unusable)."""
    if reader.metadata is None or reader.metadata_problem:
        return {}
    entries = reader.metadata.get('topics_with_message_count')
    out: Dict[str, int] = {}
    for entry in entries if isinstance(entries, list) else []:
        try:
            out[str(entry['topic_metadata']['name'])] = int(entry['message_count'])
        except (KeyError, TypeError, ValueError):
            return {}
    return out


def judge(reader: BagReader) -> BagVerdict:
    """Return the verdict on the bag ``reader`` opened (one pass over the file, if not done)."""
    damage = reader.verify()
    verdict = BagVerdict(str(reader.path), damage=damage, metadata=reader.metadata_problem,
                         missing_crcs=reader.missing_crcs(),
                         cut_short=None if reader.complete else reader.problem or
                         f'{reader.file.name} is not complete')
    if not reader.complete:
        # The recorder writes metadata.yaml after the chunks it counts: a killed one lists
        # no more than the file holds, a file truncated afterwards less than it lists.
        for topic, listed in sorted(listed_counts(reader).items()):
            held = reader.counts.get(topic, 0) + sum((d.lost or {}).get(topic, 0)
                                                     for d in damage)
            if listed > held:
                verdict.truncated.append(f'the file holds {held:,} of the {listed:,} {topic} '
                                         'messages its metadata.yaml lists: truncated')
    if damage:
        verdict.origin_ns = reader.origin_ns()
    return verdict
