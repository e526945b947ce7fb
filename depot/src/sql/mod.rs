//! One way to run the depot's SQL on either store: SQLite (embedded, one
//! file) or PostgreSQL (a server, for a whole network).
//!
//! The depot's statements are written once, in the SQL both engines read,
//! with SQLite's numbered parameters (`?1`); for PostgreSQL they become
//! `$1`. Values cross as [`Value`], rows come back as [`Row`], and every
//! unit of work is a [`Tx`]: reads too, so that a report sees one
//! snapshot.

mod lite;
mod pg;

use std::fmt;

pub use pg::PgConfigError;
pub(crate) use pg::connect as pg_connect;

/// A value bound to a statement or read from a row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
    Blob(Vec<u8>),
}

impl Value {
    fn kind(&self) -> &'static str {
        match self {
            Value::Null => "NULL",
            Value::Int(_) => "an integer",
            Value::Real(_) => "a real",
            Value::Text(_) => "text",
            Value::Blob(_) => "a blob",
        }
    }
}

impl From<i64> for Value {
    fn from(v: i64) -> Value {
        Value::Int(v)
    }
}
impl From<f64> for Value {
    fn from(v: f64) -> Value {
        Value::Real(v)
    }
}
impl From<bool> for Value {
    fn from(v: bool) -> Value {
        Value::Int(i64::from(v))
    }
}
impl From<&str> for Value {
    fn from(v: &str) -> Value {
        Value::Text(v.to_string())
    }
}
impl From<String> for Value {
    fn from(v: String) -> Value {
        Value::Text(v)
    }
}
impl From<&String> for Value {
    fn from(v: &String) -> Value {
        Value::Text(v.clone())
    }
}
impl From<&[u8]> for Value {
    fn from(v: &[u8]) -> Value {
        Value::Blob(v.to_vec())
    }
}
impl<T: Into<Value>> From<Option<T>> for Value {
    fn from(v: Option<T>) -> Value {
        v.map_or(Value::Null, Into::into)
    }
}
impl<T: Clone + Into<Value>> From<&Option<T>> for Value {
    fn from(v: &Option<T>) -> Value {
        v.clone().map_or(Value::Null, Into::into)
    }
}

/// A statement's arguments: `args![a, b, c]` for `?1, ?2, ?3`.
macro_rules! args {
    ($($e:expr),* $(,)?) => { &[$($crate::sql::Value::from($e)),*] };
}
pub(crate) use args;

/// A value read from a row, by the Rust type it is read as.
pub(crate) trait FromValue: Sized {
    const WANTED: &'static str;
    fn from_value(v: &Value) -> Option<Self>;
}

impl FromValue for i64 {
    const WANTED: &'static str = "an integer";
    fn from_value(v: &Value) -> Option<i64> {
        match v {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }
}
impl FromValue for f64 {
    const WANTED: &'static str = "a number";
    fn from_value(v: &Value) -> Option<f64> {
        match v {
            Value::Real(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            _ => None,
        }
    }
}
impl FromValue for bool {
    const WANTED: &'static str = "a boolean";
    fn from_value(v: &Value) -> Option<bool> {
        match v {
            Value::Int(i) => Some(*i != 0),
            _ => None,
        }
    }
}
impl FromValue for String {
    const WANTED: &'static str = "text";
    fn from_value(v: &Value) -> Option<String> {
        match v {
            Value::Text(s) => Some(s.clone()),
            _ => None,
        }
    }
}
impl FromValue for Vec<u8> {
    const WANTED: &'static str = "a blob";
    fn from_value(v: &Value) -> Option<Vec<u8>> {
        match v {
            Value::Blob(b) => Some(b.clone()),
            _ => None,
        }
    }
}
impl<T: FromValue> FromValue for Option<T> {
    const WANTED: &'static str = T::WANTED;
    fn from_value(v: &Value) -> Option<Option<T>> {
        match v {
            Value::Null => Some(None),
            v => T::from_value(v).map(Some),
        }
    }
}

/// One row of a query's result.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row(pub(crate) Vec<Value>);

impl Row {
    /// Column `i` as a `T`; a column of another type is an error that
    /// names it (a schema this build does not expect).
    pub(crate) fn get<T: FromValue>(&self, i: usize) -> Result<T, SqlError> {
        let v = self.0.get(i).unwrap_or(&Value::Null);
        T::from_value(v).ok_or(SqlError::Type {
            column: i,
            found: v.kind(),
            wanted: T::WANTED,
        })
    }
}

/// A store's statement failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SqlError {
    #[error("SQLite")]
    Sqlite(#[from] rusqlite::Error),
    #[error("PostgreSQL")]
    Postgres(#[from] tokio_postgres::Error),
    #[error("PostgreSQL connection pool")]
    Pool(#[from] deadpool_postgres::PoolError),
    #[error("column {column} is {found}, expected {wanted}")]
    Type {
        column: usize,
        found: &'static str,
        wanted: &'static str,
    },
}

impl SqlError {
    /// True unless the message itself is at fault (a value the store
    /// refuses: a constraint, a type, a size), which the same message
    /// would meet again. Everything else is the store's (a lost
    /// connection, a server restarting or read-only, a lock, a deadlock, a
    /// full or damaged disk, even a fault of ours that every message
    /// meets): the message waits, unacknowledged, for the store to take it.
    pub(crate) fn is_transient(&self) -> bool {
        if self.is_missing_partition() {
            return true;
        }
        match self {
            SqlError::Sqlite(e) => !lite::is_message_fault(e),
            SqlError::Postgres(e) => !pg::is_message_fault(e),
            SqlError::Pool(_) => true,
            SqlError::Type { .. } => false,
        }
    }
}

impl SqlError {
    /// PostgreSQL found no month partition for a row: one made earlier
    /// was dropped (by retention or by hand). Made again, the row fits.
    /// (A check violation that names no constraint: a CHECK of ours
    /// always has one.)
    pub(crate) fn is_missing_partition(&self) -> bool {
        match self {
            SqlError::Postgres(e) => e.as_db_error().is_some_and(|d| {
                *d.code() == tokio_postgres::error::SqlState::CHECK_VIOLATION
                    && d.constraint().is_none()
            }),
            _ => false,
        }
    }
}

/// A connection to either store, or a pool of them.
pub(crate) enum Db {
    Lite(rusqlite::Connection),
    Pg(deadpool_postgres::Pool),
}

impl fmt::Debug for Db {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Db::Lite(_) => f.write_str("Db::Lite"),
            Db::Pg(p) => write!(f, "Db::Pg({:?})", p.status()),
        }
    }
}

/// One connection taken for a unit of work. (Short-lived, on the stack:
/// the pooled connection's size does not matter.)
#[allow(clippy::large_enum_variant)]
pub(crate) enum Session<'a> {
    Lite(&'a mut rusqlite::Connection),
    Pg(deadpool_postgres::Object),
}

/// A transaction on either store; dropped without [`Tx::commit`], it
/// rolls back.
pub(crate) enum Tx<'a> {
    Lite(rusqlite::Transaction<'a>),
    Pg(deadpool_postgres::Transaction<'a>),
}

impl Db {
    /// A connection: SQLite's own, or one from the pool.
    pub(crate) async fn session(&mut self) -> Result<Session<'_>, SqlError> {
        Ok(match self {
            Db::Lite(c) => Session::Lite(c),
            Db::Pg(p) => Session::Pg(p.get().await?),
        })
    }

    pub(crate) fn is_postgres(&self) -> bool {
        matches!(self, Db::Pg(_))
    }
}

impl Session<'_> {
    /// Begins a transaction that writes: on SQLite it takes the write
    /// lock at once (`BEGIN IMMEDIATE`), so that two consumers on one file
    /// queue for it instead of failing half-way with "database is locked".
    pub(crate) async fn begin(&mut self) -> Result<Tx<'_>, SqlError> {
        Ok(match self {
            Session::Lite(c) => {
                Tx::Lite(c.transaction_with_behavior(rusqlite::TransactionBehavior::Immediate)?)
            }
            Session::Pg(c) => Tx::Pg(c.transaction().await?),
        })
    }

    /// Begins a transaction that only reads: one snapshot for all its
    /// queries.
    pub(crate) async fn begin_read(&mut self) -> Result<Tx<'_>, SqlError> {
        Ok(match self {
            Session::Lite(c) => Tx::Lite(c.transaction()?),
            Session::Pg(c) => Tx::Pg(
                c.build_transaction()
                    .isolation_level(tokio_postgres::IsolationLevel::RepeatableRead)
                    .read_only(true)
                    .start()
                    .await?,
            ),
        })
    }
}

impl Tx<'_> {
    /// Runs a statement; the number of rows it changed.
    pub(crate) async fn exec(&mut self, sql: &str, args: &[Value]) -> Result<u64, SqlError> {
        match self {
            Tx::Lite(t) => lite::exec(t, sql, args),
            Tx::Pg(t) => pg::exec(t, sql, args).await,
        }
    }

    /// Runs statements with no arguments, one after another (a migration).
    pub(crate) async fn batch(&mut self, sql: &str) -> Result<(), SqlError> {
        match self {
            Tx::Lite(t) => Ok(t.execute_batch(sql)?),
            Tx::Pg(t) => Ok(t.batch_execute(sql).await?),
        }
    }

    /// Every row of a query.
    pub(crate) async fn query(&mut self, sql: &str, args: &[Value]) -> Result<Vec<Row>, SqlError> {
        match self {
            Tx::Lite(t) => lite::query(t, sql, args),
            Tx::Pg(t) => pg::query(t, sql, args).await,
        }
    }

    /// The first row of a query, if any.
    pub(crate) async fn query_opt(
        &mut self,
        sql: &str,
        args: &[Value],
    ) -> Result<Option<Row>, SqlError> {
        Ok(self.query(sql, args).await?.into_iter().next())
    }

    /// Column 0 of a query that always returns one row (a `COUNT`).
    pub(crate) async fn scalar<T: FromValue>(
        &mut self,
        sql: &str,
        args: &[Value],
    ) -> Result<T, SqlError> {
        let row = self.query_opt(sql, args).await?.unwrap_or(Row(Vec::new()));
        row.get(0)
    }

    pub(crate) fn is_postgres(&self) -> bool {
        matches!(self, Tx::Pg(_))
    }

    pub(crate) async fn commit(self) -> Result<(), SqlError> {
        match self {
            Tx::Lite(t) => Ok(t.commit()?),
            Tx::Pg(t) => Ok(t.commit().await?),
        }
    }
}

/// Runs a future to its end on a runtime of its own: the depot's queries
/// are async (PostgreSQL's driver is), its command-line readers are not.
pub(crate) fn block_on<F: std::future::Future>(f: F) -> std::io::Result<F::Output> {
    Ok(tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?
        .block_on(f))
}
