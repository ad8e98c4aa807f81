"""``afm-bag``: look into and repair recorded bags.

``afm-bag info BAG`` prints topics, types, counts, whether the file is
complete, whose parameters it holds and any damaged part.  ``afm-bag check
BAG`` verifies every CRC of the file (chunks, data section, summary) and the
folder's ``metadata.yaml`` -- the verdict every reader gives
(:mod:`afm_msgs_py.bag.verdict`) -- and exits 0 if the bag is intact and complete, 1 if
it is damaged, truncated or cut short, naming each damaged part with its time span and the
messages lost, or if a part has no CRC to verify (``--allow-missing-crc``:
reported, not failed).  ``afm-bag params BAG --output FILE.yaml`` writes the
run's stored parameters as one params file (pass it to the nodes or the launch
scripts to repeat the run).  ``afm-bag reindex BAG`` rewrites a bag cut short by
a killed recorder, or one whose ``metadata.yaml`` rosbag2 cannot use, into a
complete one (summary, footer, metadata.yaml), like ``ros2 bag reindex``.  Exit
2 with one line on a missing, corrupt or unusable bag.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path
from typing import List, Optional

import yaml

from afm_msgs_py.bag import BagReader, BagWriter
from afm_msgs_py.bag.metadata import read_metadata, write_metadata
from afm_msgs_py.bag.verdict import judge
from afm_msgs_py.cli.pipes import tolerate_closed_stdout
from afm_msgs_py.errors import BagError

__all__ = ['check', 'main', 'reindex']


def reindex(path: str) -> int:
    """Rewrite a cut-short bag (or a bad metadata.yaml) as a complete one; return its count."""
    reader = BagReader(path)
    if reader.complete and not reader.metadata_problem:
        raise BagError(f'bag {path} is complete already; nothing to reindex')
    folder = Path(path)
    if not folder.is_dir():
        raise BagError(f'{path} is a bare .mcap file; reindex works on bag folders')
    staging = folder.parent / f'.{folder.name}.reindex'
    if staging.exists():
        shutil.rmtree(staging)
    try:
        with BagWriter(staging) as out:
            for topic, type_name in reader.topics.items():
                qos = yaml.safe_load(reader.qos.get(topic) or '[]') or None
                out.add_topic(topic, type_name, qos)
            for node, text in reader.parameters().items():
                out.set_parameters(node, text)
            for msg in reader.messages():
                out.write(msg.topic, msg.data, msg.log_time, msg.publish_time)
            count = out.message_count
        new_file = staging / f'{staging.name}_0.mcap'
        os.replace(new_file, reader.file)
        # Keep the original file name in metadata.yaml.
        info = read_metadata(staging) or {}
        info['relative_file_paths'] = [reader.file.name]
        entries = info.get('files')
        for entry in entries if isinstance(entries, list) else []:
            entry['path'] = reader.file.name
        write_metadata(folder, info)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return count


def check(path: str, allow_missing_crc: bool = False) -> int:
    """Print the verdict on a bag; return 0 if intact, complete and verified, else 1.

    The verdict every reader gives (:func:`afm_msgs_py.bag.verdict.judge`).  A part
    without CRC (a writer that did not compute it) cannot be verified: it fails the
    check unless ``allow_missing_crc``, and is reported either way.
    """
    reader = BagReader(path)
    verdict = judge(reader)
    for line in verdict.findings():
        print(f'{path}: {line}')
    if verdict.cut_short:
        print(f'{path}: {verdict.cut_short} (afm-bag reindex makes it complete)')
    for part in verdict.missing_crcs:
        print(f'{path}: NOT VERIFIED {part}')
    if verdict.damaged or verdict.cut_short:
        return 1
    if verdict.missing_crcs and not allow_missing_crc:
        print(f'{path}: cannot be verified intact ({reader.message_count:,} messages; rewrite '
              'it with every CRC, or pass --allow-missing-crc to accept what was checked)')
        return 1
    verdict_text = 'every CRC holds' if not verdict.missing_crcs else 'every CRC it has holds'
    print(f'{path}: intact and complete ({reader.message_count:,} messages, {verdict_text})')
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    """Run; exit 0, or 2 with a message."""
    tolerate_closed_stdout()                     # afm-bag info BAG | head
    parser = argparse.ArgumentParser(prog='afm-bag', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    sub.add_parser('info', help='topics, counts, completeness, damage').add_argument('bag')
    p = sub.add_parser('check', help='verify every CRC; exit 0 intact, 1 damaged, cut short '
                       'or without a CRC')
    p.add_argument('bag')
    p.add_argument('--allow-missing-crc', action='store_true',
                   help='accept a bag whose writer left some CRCs out (0): report them, '
                   'exit 0 if every CRC present holds')
    p = sub.add_parser('params', help="write the run's parameters as a params file")
    p.add_argument('bag')
    p.add_argument('--output', required=True, help='params file to write (must not exist)')
    sub.add_parser('reindex', help='make a cut-short bag complete').add_argument('bag')
    args = parser.parse_args(argv)
    try:
        if args.command == 'info':
            print(BagReader(args.bag).describe())
        elif args.command == 'check':
            return check(args.bag, args.allow_missing_crc)
        elif args.command == 'params':
            params = BagReader(args.bag).parameters()
            if not params:
                raise BagError(f'bag {args.bag} holds no node parameters (recorded without '
                               'the recorder, or no node answered its parameter services)')
            if os.path.exists(args.output):
                raise BagError(f'{args.output} exists; choose a new file name')
            with open(args.output, 'x', encoding='utf-8') as f:
                f.write('# parameters of the recorded run ' + args.bag + '\n')
                for node in sorted(params):
                    f.write(params[node])
            print(f'wrote {args.output} ({", ".join(sorted(params))})')
        else:
            count = reindex(args.bag)
            print(f'reindexed {args.bag}: {count} messages, complete')
    except (BagError, OSError) as err:
        print(f'afm-bag: error: {err}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
