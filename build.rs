//! Records the git commit the binary is built from (`SCCLOC_GIT_COMMIT`, read with
//! `option_env!`), so run records say which code produced them. A `SCCLOC_GIT_COMMIT` set in the
//! build's environment wins (deploy/Dockerfile passes it, the build context having no .git);
//! otherwise `git rev-parse`, and outside a git checkout (a source tarball) it is not set.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let o = Command::new("git").args(args).output().ok().filter(|o| o.status.success())?;
    String::from_utf8(o.stdout).ok().map(|s| s.trim().to_string()).filter(|s| !s.is_empty())
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=SCCLOC_GIT_COMMIT");
    if let Some(c) = std::env::var("SCCLOC_GIT_COMMIT").ok().filter(|c| !c.trim().is_empty()) {
        println!("cargo:rustc-env=SCCLOC_GIT_COMMIT={}", c.trim());
        return;
    }
    let Some(commit) = git(&["rev-parse", "--short=12", "HEAD"]) else { return };
    println!("cargo:rustc-env=SCCLOC_GIT_COMMIT={commit}");
    // Rebuild when HEAD moves: a checkout rewrites HEAD, a commit the branch's ref (which lives
    // in the common git directory for a worktree, or in packed-refs).
    let mut watch = vec![git(&["rev-parse", "--git-path", "HEAD"]), git(&["rev-parse", "--git-path", "packed-refs"])];
    if let Some(r) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watch.push(git(&["rev-parse", "--git-path", &r]));
    }
    for p in watch.into_iter().flatten().filter(|p| std::path::Path::new(p).exists()) {
        println!("cargo:rerun-if-changed={p}");
    }
}
