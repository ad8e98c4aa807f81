"""The results folder of a sweep: a row journal, the tables, and resuming.

``DIR/study.json`` records what the rows depend on that is not varied (the
base sections, duration, after, controller and filter overrides: the study's
fingerprint) and the column order.  ``DIR/results.csv`` is appended one row
at a time as runs finish (flushed, so an interrupted or killed sweep keeps
every finished row); ``DIR/results.parquet`` is written from all rows at the
end and on an interrupt.  A folder is resumed only by a study with the same
fingerprint; its successful rows are kept and skipped, failed ones re-run.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
from typing import Any, Dict, List, Sequence

from afm_controllers.study.sweep import METRICS, Run, Study, SweepError, section_of

__all__ = ['ResultsFolder', 'COLUMNS_AFTER']

#: Columns after the varied parameters and the draw index (a scan study's: its metrics).
COLUMNS_AFTER = METRICS + ('wall_s', 'worker', 'error')


class ResultsFolder:
    """Rows of one study in ``path``: load what is there, append, write the tables."""

    def __init__(self, path: str, study: Study, *, force: bool = False) -> None:
        self.path = path
        self.study = study
        self._after = study.metrics + ('wall_s', 'worker', 'error')
        self._floats = set(study.metrics) | {'wall_s'}
        self.columns = ['run', *study.varied] + (['draw'] if study.draws else []) + \
            list(self._after)
        self.rows: Dict[str, Dict[str, Any]] = {}
        meta = os.path.join(path, 'study.json')
        if os.path.exists(path) and not os.path.isdir(path):
            raise SweepError(f'--output {path} exists and is not a folder')
        self._clear = False
        if os.path.isdir(path) and os.listdir(path):
            if force:
                self._clear = True         # at start(): nothing is removed by a refused command
            elif not os.path.exists(meta):
                raise SweepError(f'--output {path} is not empty and holds no sweep; choose a '
                                 'new folder (or --force to clear it)')
            else:
                self._load(meta)

    def _load(self, meta: str) -> None:
        with open(meta, encoding='utf-8') as fh:
            recorded = json.load(fh)
        if recorded.get('fingerprint') != self.study.fingerprint():
            raise SweepError(f'--output {self.path} holds another study (different base file, '
                             'duration, after, controller or filter); use a new folder, or '
                             '--force to start over')
        if recorded.get('columns') != self.columns:
            raise SweepError(f'--output {self.path} holds this study with other varied '
                             f'parameters ({", ".join(recorded.get("columns", [])[1:4])}...); '
                             'use a new folder, or --force to start over')
        journal = os.path.join(self.path, 'results.csv')
        if not os.path.exists(journal):
            return
        with open(journal, newline='', encoding='utf-8') as fh:
            for row in csv.DictReader(fh):
                self.rows[row['run']] = self._typed(row)

    def _typed(self, row: Dict[str, str]) -> Dict[str, Any]:
        out: Dict[str, Any] = {}
        for name in self.columns:
            text = row.get(name, '')
            if name in self._floats:
                out[name] = float(text) if text else math.nan
            elif name == 'draw':
                out[name] = int(text)
            elif name in ('run', 'worker', 'error'):
                out[name] = text
            else:
                default = section_of(name, self.study.kind)[1].default
                kind = type(default)
                out[name] = (text == 'True') if kind is bool else kind(text)
        return out

    @property
    def done(self) -> Dict[str, Dict[str, Any]]:
        """Return the successful rows by run key."""
        return {k: r for k, r in self.rows.items() if not r['error']}

    def pending(self, runs: Sequence[Run]) -> List[Run]:
        """Return the runs without a successful row."""
        done = self.done
        return [run for run in runs if run.key not in done]

    def start(self) -> None:
        """Create the folder and write ``study.json``; keep the journal's successful rows."""
        if self._clear:
            for name in ('results.csv', 'results.parquet', 'report.md', 'study.json'):
                _remove(os.path.join(self.path, name))
            shutil.rmtree(os.path.join(self.path, 'plots'), ignore_errors=True)
        os.makedirs(self.path, exist_ok=True)
        with open(os.path.join(self.path, 'study.json'), 'w', encoding='utf-8') as fh:
            json.dump({'fingerprint': self.study.fingerprint(), 'columns': self.columns,
                       'duration': self.study.duration, 'after': self.study.after,
                       'controller': self.study.controller, 'filter': self.study.filter_kind,
                       'seed': self.study.seed, 'draws': self.study.n_draws}, fh, indent=1)
        # Failed rows will be re-run: rewrite the journal with the successful ones only.
        self.rows = dict(self.done)
        with open(self._journal, 'w', newline='', encoding='utf-8') as fh:
            writer = csv.DictWriter(fh, self.columns)
            writer.writeheader()
            for row in self.rows.values():
                writer.writerow(row)

    @property
    def _journal(self) -> str:
        return os.path.join(self.path, 'results.csv')

    def add(self, run: Run, result: Dict[str, Any]) -> Dict[str, Any]:
        """Append ``run``'s row (its values and ``result``) to the journal; return the row."""
        row: Dict[str, Any] = {'run': run.key, **run.values}
        if self.study.draws:
            row['draw'] = run.draw
        row.update({name: result.get(name, math.nan if name in self._floats else '')
                    for name in self._after})
        self.rows[run.key] = row
        with open(self._journal, 'a', newline='', encoding='utf-8') as fh:
            csv.DictWriter(fh, self.columns).writerow(row)
            fh.flush()
            os.fsync(fh.fileno())
        return row

    def ordered(self, runs: Sequence[Run]) -> List[Dict[str, Any]]:
        """Return the rows in the study's run order (runs without a row left out)."""
        return [self.rows[run.key] for run in runs if run.key in self.rows]

    def write_tables(self, runs: Sequence[Run]) -> None:
        """Rewrite ``results.csv`` in run order and write ``results.parquet`` beside it."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        rows = self.ordered(runs)
        tmp = self._journal + '.tmp'
        with open(tmp, 'w', newline='', encoding='utf-8') as fh:
            writer = csv.DictWriter(fh, self.columns)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self._journal)
        table = pa.table({name: [row[name] for row in rows] for name in self.columns})
        pq.write_table(table, os.path.join(self.path, 'results.parquet'))


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass
