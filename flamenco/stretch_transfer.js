// SPDX-License-Identifier: GPL-3.0-or-later

/* Stretch Transfer on a Flamenco farm: one Flamenco task per task of a job file.

A Stretch Transfer job file (JSON, docs/batch.md) lists transfer tasks; batch.py runs one of
them with `--job FILE --task NAME`. This job type runs each of them on a Worker, with the
Worker's own Blender (the Manager's `{blender}` variable) and the installed extension's
command line:

    {blender} {blenderArgs} --command stretch_transfer --job FILE --task NAME

A task that names others in its `after` list waits for them (their outputs are its input). A
last task merges the tasks' reports (`--summary`) once all of them are done.

The job compiler cannot read the job file (it runs inside the Manager, which may not see the
shared storage), so the submitter sends the task list along in the hidden `tasks` setting:
flamenco/submit_job.py reads the job file, checks it and fills it in. Install: copy this file
into the `scripts/` folder next to the flamenco-manager executable (docs/farm.md); the job
type's name is the file's, `stretch-transfer`.
*/

const JOB_TYPE = {
    label: "Stretch Transfer",
    description: "Transfer shape keys, poses and animation between meshes of the same topology: " +
        "one task per task of a Stretch Transfer job file",
    settings: [
        { key: "job_file", type: "string", subtype: "file_path", required: true,
          description: "The Stretch Transfer job file (JSON) on shared storage; its relative " +
              "paths are relative to its folder" },
        { key: "tasks", type: "string", required: true, visible: "hidden",
          description: "The job file's tasks as JSON, in its order: " +
              "[{\"name\": ..., \"after\": [names], \"folders\": [output folders]}], " +
              "filled in by the submitter" },
        { key: "output_folder", type: "string", subtype: "dir_path", visible: "web",
          description: "Where the outputs and reports land (the folder holding all of them; " +
              "filled in by the submitter)" },
        { key: "workers", type: "int32", default: 0, propargs: { min: 0, max: 256 },
          description: "Solves each task runs at once (batch.py --workers K, never more " +
              "than the Worker's cores); 0 leaves batch.py's default, every core" },
        { key: "skip_done", type: "bool", default: false,
          description: "Skip tasks whose output is already there and up to date " +
              "(batch.py --skip-done), e.g. when submitting a job again after fixing one task" },
        { key: "summary_report", type: "string", subtype: "file_path", default: "",
          description: "The merged report of all tasks (batch.py --summary --report), written " +
              "by a last task; leave empty for no summary task" },
        { key: "batch_script", type: "string", subtype: "file_path", default: "",
          visible: "submission",
          description: "Leave empty to run the extension's command (--command " +
              "stretch_transfer). Otherwise the installed batch.py as the Workers see it, " +
              "run with --python (e.g. a Manager variable: {stretch_transfer}/batch.py)" },
    ],
};

function compileJob(job) {
    const settings = job.settings;
    const jobFile = nonEmptyString(settings.job_file, "job_file");
    const entries = parseTaskList(settings.tasks);
    const workers = settings.workers === undefined ? 0 : settings.workers;
    if (!Number.isInteger(workers) || workers < 0) {
        throw `workers must be a whole number of at least 0, not ${workers}`;
    }
    const jobFolder = path.dirname(jobFile);

    const transferTasks = entries.map((entry, index) =>
        authorTransferTask(settings, jobFile, jobFolder, entry, index, workers));
    const taskByName = new Map(entries.map((entry, index) => [entry.name, transferTasks[index]]));
    entries.forEach((entry, index) => {
        for (const name of entry.after) {
            transferTasks[index].addDependency(taskByName.get(name));
        }
    });

    const summaryReport = (settings.summary_report || "").trim();
    let summaryTask = null;
    if (summaryReport) {
        summaryTask = authorSummaryTask(settings, jobFile, resolve(jobFolder, summaryReport));
        for (const task of transferTasks) {
            summaryTask.addDependency(task);
        }
    }

    // job.addTask() stores a copy of the task: its dependencies must all be in place before.
    for (const task of transferTasks) {
        job.addTask(task);
    }
    if (summaryTask) {
        job.addTask(summaryTask);
    }
}

// One job-file task: make its output folders, then run Blender on it.
function authorTransferTask(settings, jobFile, jobFolder, entry, index, workers) {
    const task = author.Task(entry.name, "blender");
    for (const folder of entry.folders) {
        task.addCommand(author.Command("make-directory", { path: resolve(jobFolder, folder) }));
    }
    // batch.py's --task takes an index or a name; a name of digits alone would read as an index.
    const taskArgument = /^[0-9]+$/.test(entry.name) ? String(index) : entry.name;
    const taskArguments = ["--job", jobFile, "--task", taskArgument];
    if (workers > 0) {
        taskArguments.push("--workers", String(workers));
    }
    if (settings.skip_done) {
        taskArguments.push("--skip-done");
    }
    task.addCommand(blenderCommand(settings, taskArguments));
    return task;
}

function authorSummaryTask(settings, jobFile, summaryReport) {
    const task = author.Task("summary", "blender");
    task.addCommand(author.Command("make-directory", { path: path.dirname(summaryReport) }));
    task.addCommand(blenderCommand(settings, ["--job", jobFile, "--summary",
                                              "--report", summaryReport]));
    return task;
}

// The Worker's Blender on the extension's command line, in background mode.
function blenderCommand(settings, stretchTransferArguments) {
    const batchScript = (settings.batch_script || "").trim();
    // `--command` implies background mode and needs the extension installed and enabled in
    // the Worker's Blender; `--python` runs batch.py from wherever it is installed.
    const entry = batchScript
        ? ["--background", "--python", batchScript, "--"]
        : ["--command", "stretch_transfer"];
    return author.Command("blender-render", {
        exe: "{blender}",
        exeArgs: "{blenderArgs}",
        argsBefore: [],
        // No .blend on Blender's command line: the job file names each task's scene. The
        // Worker refuses a blender-render command without this key, so it is given empty.
        blendfile: "",
        args: entry.concat(stretchTransferArguments),
    });
}

// The hidden `tasks` setting, checked: unique names, known `after` names, no cycles.
function parseTaskList(text) {
    const json = nonEmptyString(text, "tasks");
    let entries;
    try {
        entries = JSON.parse(json);
    } catch (error) {
        throw `the tasks setting is not valid JSON: ${error}`;
    }
    if (!Array.isArray(entries) || entries.length === 0) {
        throw "the tasks setting must be a non-empty JSON list of tasks";
    }
    const names = new Set();
    const checked = entries.map((entry, index) => {
        if (entry === null || typeof entry !== "object" || Array.isArray(entry)) {
            throw `task ${index} in the tasks setting is not a JSON object`;
        }
        const name = entry.name === undefined ? `task-${index}` : entry.name;
        if (typeof name !== "string" || name.trim() === "") {
            throw `task ${index} has no usable name: ${JSON.stringify(entry.name)}`;
        }
        if (names.has(name)) {
            throw `two tasks are named "${name}"`;
        }
        names.add(name);
        return {
            name: name,
            after: stringList(entry.after, `the after list of task "${name}"`),
            folders: stringList(entry.folders, `the folders of task "${name}"`),
        };
    });
    for (const entry of checked) {
        for (const other of entry.after) {
            if (!names.has(other)) {
                throw `task "${entry.name}" comes after "${other}", which is not a task of this job`;
            }
        }
    }
    checkForCycles(checked);
    return checked;
}

// Flamenco does not check dependencies for cycles; a job with one would wait forever.
function checkForCycles(entries) {
    const afterByName = new Map(entries.map((entry) => [entry.name, entry.after]));
    const state = new Map(); // name -> "visiting" | "done"
    function visit(name, trail) {
        if (state.get(name) === "done") {
            return;
        }
        if (state.get(name) === "visiting") {
            const cycle = trail.slice(trail.indexOf(name)).concat([name]);
            throw `the tasks wait for each other in a cycle: ${cycle.join(" -> ")}`;
        }
        state.set(name, "visiting");
        for (const other of afterByName.get(name)) {
            visit(other, trail.concat([name]));
        }
        state.set(name, "done");
    }
    for (const entry of entries) {
        visit(entry.name, []);
    }
}

function stringList(value, what) {
    if (value === undefined || value === null) {
        return [];
    }
    if (!Array.isArray(value) || !value.every((item) => typeof item === "string" && item !== "")) {
        throw `${what} must be a list of non-empty strings, not ${JSON.stringify(value)}`;
    }
    return value;
}

function nonEmptyString(value, key) {
    if (typeof value !== "string" || value.trim() === "") {
        throw `the ${key} setting is required`;
    }
    return value.trim();
}

// A path of the job file (relative to its folder) as the Workers see it. Absolute paths and
// paths starting with a Manager variable ({shared}/...) are kept as they are.
function resolve(folder, filePath) {
    if (/^([A-Za-z]:)?[\\/]/.test(filePath) || filePath.startsWith("{")) {
        return filePath;
    }
    return path.join(folder, filePath);
}
