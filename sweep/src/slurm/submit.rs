//! Writing the scripts and submitting them: sbatch, through a [`Client`].

use super::*;

/// How the Slurm commands are run: the environment they get on top of this process's (a
/// `SLURM_CONF` of a test cluster, for one).
#[derive(Debug, Clone, Default)]
pub struct Client {
    pub env: Vec<(OsString, OsString)>,
}

impl Client {
    /// A client whose commands get `key=value` too.
    pub fn with_env(mut self, key: impl Into<OsString>, value: impl Into<OsString>) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    pub(super) fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        // Times as `2026-01-01T12:00:00` whatever the user's SLURM_TIME_FORMAT says.
        c.env("SLURM_TIME_FORMAT", "standard");
        c.envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// Runs `program args`; its stdout, or an error that names it and quotes its stderr.
    /// `absent` is a stderr text that means "no such job" (an empty answer, not a failure).
    pub(super) fn run(&self, program: &str, args: &[&OsStr], absent: Option<&str>) -> Result<String> {
        let shown = || {
            let a: Vec<String> = args.iter().map(|a| a.to_string_lossy().into_owned()).collect();
            format!("{program} {}", a.join(" "))
        };
        let out = self.command(program).args(args).output().map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                anyhow!("{program} not found: is this a Slurm login node? (Slurm's commands must be on PATH)")
            } else {
                anyhow!("cannot run {}: {e}", shown())
            }
        })?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        if !out.status.success() {
            if absent.is_some_and(|a| stderr.contains(a)) {
                return Ok(String::new());
            }
            bail!("{} failed ({}): {}", shown(), out.status, stderr.trim());
        }
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }
}

/// Writes `OUT/slurm/` (plan, scripts, logs folder) and returns the two scripts' paths.
pub fn write_files(plan: &Plan) -> Result<(PathBuf, PathBuf)> {
    let (array, merge) = scripts(plan)?;
    let dir = slurm_dir(&plan.out);
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let write = |name: &str, text: &[u8]| {
        let p = dir.join(name);
        rig_contract::files::replace_file(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
        Ok::<_, anyhow::Error>(p)
    };
    write("plan.json", &serde_json::to_vec_pretty(plan)?)?;
    Ok((write("array.sbatch", array.as_bytes())?, write("merge.sbatch", merge.as_bytes())?))
}

/// Submits the plan: writes `OUT/slurm/`, `sbatch --parsable` the array, then the merge job
/// with `--dependency=afterany:<array>` (it runs however the tasks end: the merge names what is
/// missing), and writes `jobs.json`.
pub fn submit(client: &Client, plan: &Plan) -> Result<Jobs> {
    let jobs_file = slurm_dir(&plan.out).join("jobs.json");
    if let Ok(old) = Jobs::load(&plan.out) {
        bail!(
            "{} exists: this folder was submitted already (array job {}); choose another --out, or cancel that \
             job and remove {} first",
            jobs_file.display(),
            old.array_job_id,
            slurm_dir(&plan.out).display()
        );
    }
    let (array, merge) = write_files(plan)?;
    let submitted_unix_s = unix_now();
    let (array_job_id, cluster) =
        parse_parsable(&client.run("sbatch", &[OsStr::new("--parsable"), array.as_os_str()], None)?)?;
    let dependency = format!("--dependency=afterany:{array_job_id}");
    let merge_job_id =
        match client.run("sbatch", &[OsStr::new("--parsable"), OsStr::new(&dependency), merge.as_os_str()], None) {
            Ok(text) => parse_parsable(&text)?.0,
            Err(e) => {
                return Err(e.context(format!(
                    "the array job {array_job_id} is submitted, its merge job is not: merge when it ends with \
                 `rig sweep-merge {}`, or `scancel {array_job_id}`",
                    plan.out.display()
                )));
            }
        };
    let jobs = Jobs { array_job_id, merge_job_id, shards: plan.shards, submitted_unix_s, cluster };
    rig_contract::files::replace_file(&jobs_file, &serde_json::to_vec_pretty(&jobs)?).with_context(|| {
        format!("cannot write {} (jobs {array_job_id} and {merge_job_id} are submitted)", jobs_file.display())
    })?;
    Ok(jobs)
}

pub(super) fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// `sbatch --parsable`'s answer: `ID` or `ID;CLUSTER`.
pub fn parse_parsable(text: &str) -> Result<(u64, Option<String>)> {
    let line = text.lines().map(str::trim).rfind(|l| !l.is_empty()).unwrap_or("");
    let (id, cluster) = match line.split_once(';') {
        Some((id, c)) => (id, Some(c.to_string())),
        None => (line, None),
    };
    let id = id.parse().map_err(|_| anyhow!("sbatch answered `{}`, not a job id", text.trim()))?;
    Ok((id, cluster))
}
