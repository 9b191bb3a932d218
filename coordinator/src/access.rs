//! Who may call the client API (docs/api.md, "Tokens"): the client users and their
//! tokens, read from `--client-token` (the user `default`) and `--client-tokens FILE`
//! (one `NAME TOKEN` a line), and single tokens read from a file
//! (`--worker-token-file`), so that no token needs to sit in an environment or on a
//! command line.
//!
//! No token is ever part of a `Debug` form, a log line or an error message: errors name
//! the file and the line only.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The user of the client API whose token a request carried: the owner of the jobs it
/// submits (docs/api.md). Without client tokens everybody is [`User::DEFAULT`].
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct User(pub String);

impl User {
    /// The user of `--client-token`, of an open client API, and of the jobs stored
    /// before jobs had owners (migrations/0004_job_owner.sql).
    pub const DEFAULT: &'static str = "default";

    /// The user's name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl Default for User {
    fn default() -> User {
        User(User::DEFAULT.to_string())
    }
}

impl std::fmt::Display for User {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A client user and its token. The `Debug` form shows the name only.
#[derive(Clone, PartialEq, Eq)]
pub struct ClientToken {
    /// The user's name.
    pub user: String,
    token: String,
}

impl ClientToken {
    /// The user `user`, whose token is `token`.
    pub fn new(user: impl Into<String>, token: impl Into<String>) -> ClientToken {
        ClientToken {
            user: user.into(),
            token: token.into(),
        }
    }

    /// The token a request of this user carries.
    pub fn token(&self) -> &str {
        &self.token
    }
}

impl std::fmt::Debug for ClientToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClientToken")
            .field("user", &self.user)
            .field("token", &"<hidden>")
            .finish()
    }
}

/// The shortest token of a `--client-tokens` file: 16 characters (≥ 96 bits when drawn
/// from base64, e.g. `openssl rand -base64 18`). The single `--client-token` and
/// `--worker-token` keep accepting what they always did.
pub const MIN_FILE_TOKEN: usize = 16;

/// The longest user name.
pub const MAX_NAME: usize = 64;

/// A user name: 1 to [`MAX_NAME`] of `A-Z a-z 0-9 . _ @ -` (it is shown in job views and
/// logs, so nothing that needs quoting).
pub fn valid_name(name: &str) -> bool {
    (1..=MAX_NAME).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'@' | b'-'))
}

/// A token travels in an `Authorization` header: visible ASCII only.
fn valid_token_chars(token: &str) -> bool {
    token.bytes().all(|b| b.is_ascii_graphic())
}

/// The other tokens a `--client-tokens` file must not repeat.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reserved<'a> {
    /// `--client-token`: the user `default`.
    pub default_token: Option<&'a str>,
    /// The worker token: a client token equal to it would open both APIs.
    pub worker_token: Option<&'a str>,
}

/// The client users of a `--client-tokens` file's text, in file order. `file` only
/// names the file in errors, which name the line (1-based) and never show a token.
pub fn parse_client_tokens(
    file: &Path,
    text: &str,
    reserved: Reserved<'_>,
) -> anyhow::Result<Vec<ClientToken>> {
    let at = |line: usize, message: String| anyhow::anyhow!("{}:{line}: {message}", file.display());
    let mut users: Vec<ClientToken> = Vec::new();
    let mut names: HashMap<String, usize> = HashMap::new();
    let mut tokens: HashMap<String, usize> = HashMap::new();
    if let Some(t) = reserved.default_token {
        names.insert(User::DEFAULT.to_string(), 0);
        tokens.insert(t.to_string(), 0);
    }
    for (k, line) in text.lines().enumerate() {
        let number = k + 1;
        let Some((name, token)) = client_token_line(line).map_err(|m| at(number, m))? else {
            continue;
        };
        check_repeats(name, token, &names, &tokens, reserved).map_err(|m| at(number, m))?;
        names.insert(name.to_string(), number);
        tokens.insert(token.to_string(), number);
        users.push(ClientToken::new(name, token));
    }
    Ok(users)
}

/// The name and token of one line of a `--client-tokens` file, None for a blank line
/// or a comment; the error is the message without the line.
fn client_token_line(line: &str) -> Result<Option<(&str, &str)>, String> {
    let line = line.trim();
    if line.is_empty() || line.starts_with('#') {
        return Ok(None);
    }
    let fields: Vec<&str> = line.split_whitespace().collect();
    let [name, token] = fields[..] else {
        return Err(format!(
            "expected `NAME TOKEN` (two fields separated by blanks), got {} field{}",
            fields.len(),
            if fields.len() == 1 { "" } else { "s" }
        ));
    };
    if !valid_name(name) {
        // The name is not shown: a line with its fields swapped would print a token.
        return Err(format!(
            "the name must be 1 to {MAX_NAME} of A-Z a-z 0-9 . _ @ -"
        ));
    }
    if !valid_token_chars(token) {
        return Err(format!(
            "the token of {name} has a character that is not visible ASCII"
        ));
    }
    if token.len() < MIN_FILE_TOKEN {
        return Err(format!(
            "the token of {name} is shorter than {MIN_FILE_TOKEN} characters (make one \
             with `openssl rand -base64 24`)"
        ));
    }
    Ok(Some((name, token)))
}

/// That a line's name and token repeat neither those of the lines before (`names` and
/// `tokens`, by their line; 0 for `--client-token`) nor the worker token; the error is
/// the message without the line.
fn check_repeats(
    name: &str,
    token: &str,
    names: &HashMap<String, usize>,
    tokens: &HashMap<String, usize>,
    reserved: Reserved<'_>,
) -> Result<(), String> {
    match names.get(name) {
        Some(0) => {
            return Err(format!(
                "the name {name} is the user of --client-token (DRILLID_CLIENT_TOKEN); \
                 give it another name, or drop --client-token"
            ));
        }
        Some(first) => {
            return Err(format!("duplicate name {name} (first on line {first})"));
        }
        None => {}
    }
    if reserved.worker_token == Some(token) {
        return Err(format!(
            "the token of {name} is the worker token: give workers and clients different \
             tokens"
        ));
    }
    match tokens.get(token) {
        Some(0) => Err(format!(
            "the token of {name} is the token of --client-token (DRILLID_CLIENT_TOKEN); \
             every user needs a token of its own"
        )),
        Some(first) => Err(format!(
            "the token of {name} is the token of line {first}; every user needs a \
             token of its own"
        )),
        None => Ok(()),
    }
}

/// Read and check a `--client-tokens` file (see [`parse_client_tokens`]); warns in the
/// log when others than its owner may read it.
pub fn read_client_tokens(path: &Path, reserved: Reserved<'_>) -> anyhow::Result<Vec<ClientToken>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("--client-tokens {}: {e}", path.display()))?;
    warn_if_shared(path, "--client-tokens");
    let users = parse_client_tokens(path, &text, reserved)
        .map_err(|e| anyhow::anyhow!("--client-tokens {e}"))?;
    if users.is_empty() {
        anyhow::bail!(
            "--client-tokens {}: no `NAME TOKEN` line (only blanks and comments)",
            path.display()
        );
    }
    Ok(users)
}

/// The one token of a file (`--worker-token-file`): its text trimmed, which must be a
/// single word of visible ASCII. `flag` names the option in errors.
pub fn read_token_file(path: &Path, flag: &str) -> anyhow::Result<String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("{flag} {}: {e}", path.display()))?;
    warn_if_shared(path, flag);
    let token = text.trim();
    if token.is_empty() {
        anyhow::bail!(
            "{flag} {}: the file is empty (expected one token)",
            path.display()
        );
    }
    if token.split_whitespace().nth(1).is_some() {
        anyhow::bail!(
            "{flag} {}: expected one token, found blanks inside (several words or lines)",
            path.display()
        );
    }
    if !valid_token_chars(token) {
        anyhow::bail!(
            "{flag} {}: the token has a character that is not visible ASCII",
            path.display()
        );
    }
    Ok(token.to_string())
}

/// A warning in the log (never the token) when group or others may read or write a
/// token file: anyone who can read it can act as its users.
fn warn_if_shared(path: &Path, flag: &str) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if let Ok(meta) = std::fs::metadata(path) {
            let mode = meta.permissions().mode() & 0o777;
            if mode & 0o077 != 0 {
                tracing::warn!(
                    file = %path.display(),
                    mode = format!("{mode:03o}"),
                    "{flag}: the token file is accessible to group or others; `chmod 600` it"
                );
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (path, flag);
}

/// A token as a `Debug` form shows it: whether there is one, never what it is.
pub fn hidden(token: &Option<String>) -> Option<&'static str> {
    token.as_ref().map(|_| "<hidden>")
}

/// The tokens the service checks. `coordinator serve` replaces them whole when it
/// re-reads its token files (SIGHUP), so a request is checked against either the old set
/// or the new one. The `Debug` form hides every token.
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Credentials {
    /// The token of the user `default` (`--client-token`).
    pub client_token: Option<String>,
    /// The named client users (`--client-tokens FILE`), names and tokens all distinct.
    pub client_tokens: Vec<ClientToken>,
    /// The token of the worker protocol; None: the worker protocol is open.
    pub worker_token: Option<String>,
}

impl Credentials {
    /// Whether the client API needs a token: `--client-token` or `--client-tokens`.
    pub fn has_client_tokens(&self) -> bool {
        self.client_token.is_some() || !self.client_tokens.is_empty()
    }

    /// Every client user with its token: `default` (`--client-token`) first, then the
    /// users of `--client-tokens` in file order.
    pub fn client_users(&self) -> impl Iterator<Item = (&str, &str)> {
        self.client_token
            .iter()
            .map(|t| (User::DEFAULT, t.as_str()))
            .chain(
                self.client_tokens
                    .iter()
                    .map(|c| (c.user.as_str(), c.token())),
            )
    }
}

impl std::fmt::Debug for Credentials {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Credentials")
            .field("client_token", &hidden(&self.client_token))
            .field("client_tokens", &self.client_tokens)
            .field("worker_token", &hidden(&self.worker_token))
            .finish()
    }
}

/// Where the tokens of `coordinator serve` come from: the two single tokens of the
/// command line or environment (fixed for the life of the process) and the two files,
/// read at start and again at each reload.
#[derive(Clone, Default)]
pub struct TokenSources {
    /// `--client-token` (DRILLID_CLIENT_TOKEN).
    pub client_token: Option<String>,
    /// `--client-tokens FILE`.
    pub client_tokens: Option<PathBuf>,
    /// `--worker-token` (DRILLID_WORKER_TOKEN).
    pub worker_token: Option<String>,
    /// `--worker-token-file FILE`.
    pub worker_token_file: Option<PathBuf>,
}

impl std::fmt::Debug for TokenSources {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TokenSources")
            .field("client_token", &hidden(&self.client_token))
            .field("client_tokens", &self.client_tokens)
            .field("worker_token", &hidden(&self.worker_token))
            .field("worker_token_file", &self.worker_token_file)
            .finish()
    }
}

impl TokenSources {
    /// Whether a reload can change anything: a token comes from a file.
    pub fn has_files(&self) -> bool {
        self.client_tokens.is_some() || self.worker_token_file.is_some()
    }

    /// Read the files and check the whole set: one way of giving the worker token, a
    /// worker token unlike every client token. An error names the flag, the file and,
    /// for `--client-tokens`, the line (`FILE:LINE`), never a token.
    pub fn load(&self) -> anyhow::Result<Credentials> {
        let (worker_token, worker_flag) = match (&self.worker_token_file, &self.worker_token) {
            (Some(path), Some(_)) => anyhow::bail!(
                "--worker-token-file {} and --worker-token (DRILLID_WORKER_TOKEN) are both given: \
                 give the worker token one way",
                path.display()
            ),
            (Some(path), None) => (
                Some(read_token_file(path, "--worker-token-file")?),
                "--worker-token-file",
            ),
            (None, t) => (t.clone(), "--worker-token"),
        };
        if self.client_token.is_some() && self.client_token == worker_token {
            anyhow::bail!(
                "--client-token and {worker_flag} are the same: give workers and clients different \
                 tokens (a worker's machine must not be able to submit or cancel jobs)"
            );
        }
        let client_tokens = match &self.client_tokens {
            Some(path) => read_client_tokens(
                path,
                Reserved {
                    default_token: self.client_token.as_deref(),
                    worker_token: worker_token.as_deref(),
                },
            )?,
            None => Vec::new(),
        };
        Ok(Credentials {
            client_token: self.client_token.clone(),
            client_tokens,
            worker_token,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str, reserved: Reserved<'_>) -> Result<Vec<ClientToken>, String> {
        parse_client_tokens(Path::new("/etc/drillid/tokens"), text, reserved)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn a_file_of_users_with_comments_and_blanks() {
        let users = parse(
            "# drillid users\n\nalice  tok-alice-0123456789\n\t bob@lab.example\ttok-bob-0123456789 \n",
            Reserved::default(),
        )
        .unwrap();
        assert_eq!(users.len(), 2);
        assert_eq!(users[0].user, "alice");
        assert_eq!(users[0].token(), "tok-alice-0123456789");
        assert_eq!(users[1].user, "bob@lab.example");
        let shown = format!("{users:?}");
        assert!(
            shown.contains("alice") && !shown.contains("tok-alice"),
            "{shown}"
        );
    }

    #[test]
    fn bad_lines_are_named_by_file_and_line_without_the_token() {
        let worker = "worker-token-0123456789";
        let default = "default-token-0123456789";
        let reserved = Reserved {
            default_token: Some(default),
            worker_token: Some(worker),
        };
        let cases = [
            ("alice\n", 1, "two fields"),
            ("\nalice tok-alice-0123456789 extra\n", 2, "got 3 fields"),
            ("al/ice tok-alice-0123456789\n", 1, "the name must be"),
            (
                &format!("{} tok-alice-0123456789\n", "a".repeat(65)),
                1,
                "the name must be",
            ),
            ("alice short-token\n", 1, "shorter than 16"),
            ("alice tok-alicé-0123456789\n", 1, "not visible ASCII"),
            (
                "alice tok-alice-0123456789\n# x\nalice tok-other-0123456789\n",
                3,
                "duplicate name alice (first on line 1)",
            ),
            (
                "alice tok-alice-0123456789\nbob tok-alice-0123456789\n",
                2,
                "the token of line 1",
            ),
            (&format!("alice {worker}\n"), 1, "is the worker token"),
            (&format!("alice {default}\n"), 1, "token of --client-token"),
            (
                "default tok-other-0123456789\n",
                1,
                "user of --client-token",
            ),
        ];
        for (text, line, what) in cases {
            let err = parse(text, reserved).unwrap_err();
            assert!(
                err.starts_with(&format!("/etc/drillid/tokens:{line}: ")) && err.contains(what),
                "{text:?}: {err}"
            );
            for secret in ["tok-", worker, default, "short-token"] {
                assert!(!err.contains(secret), "{text:?}: a token in {err}");
            }
        }
        // Without --client-token, `default` is a name like any other.
        assert_eq!(
            parse("default tok-other-0123456789\n", Reserved::default()).unwrap()[0].user,
            "default"
        );
    }

    #[test]
    fn names() {
        for good in ["a", "alice", "bob@lab.example", "x_y-z.0", &"n".repeat(64)] {
            assert!(valid_name(good), "{good}");
        }
        for bad in ["", "a b", "a/b", "ä", "a:b", &"n".repeat(65)] {
            assert!(!valid_name(bad), "{bad}");
        }
    }
}
