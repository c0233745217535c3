//! `ttt token create | list | revoke`: the service's API tokens, managed on its database
//! directly (no server needs to run).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};

use crate::service::{auth, db};

use super::serve::DEFAULT_DATA_DIR;

/// The token subcommands.
#[derive(Debug, Clone, Subcommand)]
pub enum TokenCommand {
    /// Create a token and print it once; only its SHA-256 is stored.
    Create {
        /// A unique name for the token (who or what uses it).
        name: String,
        /// The token sees and manages every owner's resources.
        #[arg(long)]
        admin: bool,
        #[command(flatten)]
        data: DataArg,
    },
    /// List the tokens as JSON (names, never hashes).
    List {
        #[command(flatten)]
        data: DataArg,
    },
    /// Revoke a token: requests with it get 401 from now on; what it owns stays.
    Revoke {
        /// The token's name.
        name: String,
        #[command(flatten)]
        data: DataArg,
    },
}

/// The data directory of the service.
#[derive(Debug, Clone, Args)]
pub struct DataArg {
    /// The service's data directory.
    #[arg(long = "data", default_value = DEFAULT_DATA_DIR)]
    pub data_dir: PathBuf,
}

/// Runs one token subcommand.
///
/// # Errors
/// When the database cannot be opened, the name is taken (create) or no active token has it
/// (revoke).
pub fn run_token(command: &TokenCommand) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async {
        match command {
            TokenCommand::Create { name, admin, data } => {
                let name = name.trim();
                if name.is_empty() || name.chars().any(char::is_control) {
                    bail!("a token name must be non-empty printable text");
                }
                let pool = db::open(&data.data_dir).await?;
                let token = auth::generate_token()?;
                let inserted = pool
                    .insert_token(name, &auth::hash_token(&token), *admin)
                    .await?;
                pool.close().await;
                if inserted.is_none() {
                    bail!("a token named {name:?} exists already");
                }
                eprintln!("token {name:?} created; it is shown once, keep it safe");
                super::print_text(&format!("{token}\n"))
            }
            TokenCommand::List { data } => {
                let pool = open(&data.data_dir).await?;
                let rows = pool.list_tokens().await?;
                pool.close().await;
                let list: Vec<_> = rows
                    .iter()
                    .map(|t| {
                        serde_json::json!({
                            "name": t.name,
                            "admin": t.admin,
                            "created": db::rfc3339(t.created_at),
                            "revoked": t.revoked_at.map(db::rfc3339),
                        })
                    })
                    .collect();
                super::print_json(&list)
            }
            TokenCommand::Revoke { name, data } => {
                let pool = open(&data.data_dir).await?;
                let revoked = pool.revoke_token(name).await?;
                pool.close().await;
                if !revoked {
                    bail!("no active token named {name:?}");
                }
                Ok(())
            }
        }
    })
}

/// Opens an existing data directory's database (listing or revoking in a directory that has
/// none is a mistake, not an empty list).
async fn open(data_dir: &Path) -> anyhow::Result<db::Db> {
    let path = db::database_path(data_dir);
    if !path.exists() {
        bail!(
            "no service database at {} (create a token first, or pass --data)",
            path.display()
        );
    }
    db::open(data_dir).await
}
