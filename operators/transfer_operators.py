# SPDX-License-Identifier: GPL-3.0-or-later
"""The panel's Transfer and Transfer All Shape Keys operators.

Both read ``scene.stretch_transfer`` and go through ``api.py`` (the code path scripts use),
solving every key for every target before writing anything. Only the project's own errors are
caught: they are reported to the artist and the operator is cancelled with nothing written.
"""

from __future__ import annotations

import bpy

from .. import api
from . import extension_preferences
from .operator_feedback import poll_with_message, progress_display, run_reporting_errors

POLL_SECONDS = 0.1  # how often a running transfer's progress is shown


class _TransferOnTargets:
    """Read every target's keys, solve them all at once, then write everything.

    Run from a script (``execute``, and always in background mode) the solves are waited for;
    from a button (``invoke``) they run on worker threads while the window stays responsive,
    the status line counts the keys done, and Esc cancels: nothing is written then.
    """

    bl_options = {"REGISTER", "UNDO"}  # noqa: RUF012 (Blender reads a plain set)

    def plan_for(self, settings, targets) -> api.TransferPlan:
        raise NotImplementedError

    def execute(self, context: bpy.types.Context) -> set[str]:
        settings = context.scene.stretch_transfer

        def work() -> str:
            plan = self.plan_for(settings, settings.targets(context))
            with progress_display(context, plan.total) as update:
                pending = plan.solve(
                    workers=extension_preferences.workers(context),
                    progress=lambda done, total, what: update(done, 0.0, what),
                )
            return self.write(pending)

        return run_reporting_errors(self, work)

    def invoke(self, context: bpy.types.Context, _event) -> set[str]:
        if bpy.app.background:
            return self.execute(context)
        settings = context.scene.stretch_transfer
        started = run_reporting_errors(
            self,
            lambda: self.start(context, self.plan_for(settings, settings.targets(context))),
            report_summary=False,
        )
        if started != {"FINISHED"}:
            return started
        return {"RUNNING_MODAL"}

    def start(self, context: bpy.types.Context, plan: api.TransferPlan) -> str:
        self._running = plan.start(workers=extension_preferences.workers(context))
        self._timer = context.window_manager.event_timer_add(POLL_SECONDS, window=context.window)
        context.window_manager.modal_handler_add(self)
        context.window_manager.progress_begin(0, max(plan.total, 1))
        self.show_progress(context)
        return ""

    def modal(self, context: bpy.types.Context, event) -> set[str]:
        if event.type == "ESC":
            self._running.cancel()
            self.stop(context)
            self.report({"WARNING"}, "Stretch Transfer cancelled: nothing was written")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self.show_progress(context)
        if not self._running.finished:
            return {"PASS_THROUGH"}
        self.stop(context)
        return run_reporting_errors(self, lambda: self.write(self._running.pending()))

    def show_progress(self, context: bpy.types.Context) -> None:
        running = self._running
        context.window_manager.progress_update(running.done)
        if context.workspace is not None:
            context.workspace.status_text_set(
                f"Stretch Transfer: {running.done} of {running.total} keys solved (Esc cancels)"
            )

    def stop(self, context: bpy.types.Context) -> None:
        context.window_manager.event_timer_remove(self._timer)
        context.window_manager.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def write(self, pending: list[api.PendingShapeKey]) -> str:
        outcomes = api.write_shape_keys(pending)
        for warning in dict.fromkeys(w for o in outcomes for w in o.warnings):
            self.report({"WARNING"}, warning)
        return _summary(outcomes)


def _summary(outcomes: list[api.TransferOutcome]) -> str:
    names = ", ".join(f"'{o.key.name}'" for o in outcomes[:3])
    more = f" and {len(outcomes) - 3} more" if len(outcomes) > 3 else ""
    targets = ", ".join(f"'{name}'" for name in dict.fromkeys(o.target.name for o in outcomes))
    worst = max(o.info.remaining_move for o in outcomes)
    return f"Wrote {names}{more} on {targets} (still moving at most {worst:.0e} of the size)"


class STRETCH_TRANSFER_OT_transfer(_TransferOnTargets, bpy.types.Operator):
    """Transfer the deformed source onto the target as a shape key"""

    bl_idname = "stretch_transfer.transfer"
    bl_label = "Transfer"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        return poll_with_message(cls, context.scene.stretch_transfer.transfer_problem(context))

    def plan_for(self, settings, targets) -> api.TransferPlan:
        return api.plan_shape_key(
            settings.source,
            settings.deformed_argument(),
            targets,
            name=settings.key_name or None,
            options=settings.options(),
        )


class STRETCH_TRANSFER_OT_transfer_all(_TransferOnTargets, bpy.types.Operator):
    """Transfer every shape key of the source (or those matching Only Keys) onto the target"""

    bl_idname = "stretch_transfer.transfer_all"
    bl_label = "Transfer All Shape Keys"

    @classmethod
    def poll(cls, context: bpy.types.Context) -> bool:
        settings = context.scene.stretch_transfer
        return poll_with_message(cls, settings.transfer_all_problem(context))

    def plan_for(self, settings, targets) -> api.TransferPlan:
        return api.plan_all_shape_keys(
            settings.source,
            targets,
            key_filter=settings.key_filter or None,
            options=settings.options(),
        )


classes = (STRETCH_TRANSFER_OT_transfer, STRETCH_TRANSFER_OT_transfer_all)
