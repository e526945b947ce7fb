//! [`Value`]s and rows on PostgreSQL (tokio-postgres, pooled by
//! deadpool-postgres).

use std::error::Error;
use std::str::FromStr as _;
use std::time::Duration;

use bytes::BytesMut;
use deadpool_postgres::{Manager, ManagerConfig, Pool, RecyclingMethod, Runtime, Transaction};
use tokio_postgres::NoTls;
use tokio_postgres::types::{IsNull, ToSql, Type, to_sql_checked};

use super::{Row, SqlError, Value};

/// Why a `postgres://` address cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PgConfigError {
    #[error("not a PostgreSQL connection string")]
    Url(#[source] tokio_postgres::Error),
    #[error("cannot make the connection pool")]
    Pool(#[source] deadpool_postgres::BuildError),
}

/// A pool of up to `size` connections to the server at `url`
/// (`postgres://user:password@host:port/dbname`). Connecting happens at
/// first use, so that a depot starts while its server is still down.
pub(crate) fn connect(url: &str, size: usize) -> Result<Pool, PgConfigError> {
    let mut cfg = tokio_postgres::Config::from_str(url).map_err(PgConfigError::Url)?;
    if cfg.get_application_name().is_none() {
        cfg.application_name("wayside-depot");
    }
    cfg.connect_timeout(Duration::from_secs(5));
    let mgr = Manager::from_config(
        cfg,
        NoTls,
        ManagerConfig {
            recycling_method: RecyclingMethod::Fast,
        },
    );
    Pool::builder(mgr)
        .max_size(size.max(1))
        .runtime(Runtime::Tokio1)
        .wait_timeout(Some(Duration::from_secs(10)))
        .create_timeout(Some(Duration::from_secs(10)))
        .build()
        .map_err(PgConfigError::Pool)
}

/// A value bound to a column of another type: refused, never sent as
/// the bytes of the wrong type.
#[derive(Debug, thiserror::Error)]
#[error("{value} bound to a column of type {column}")]
struct Mismatch {
    value: &'static str,
    column: String,
}

fn mismatch(v: &Value, ty: &Type) -> Box<dyn Error + Sync + Send> {
    Box::new(Mismatch {
        value: v.kind(),
        column: ty.name().to_string(),
    })
}

impl ToSql for Value {
    /// The column's type decides the wire form: the depot's integers
    /// serve `BIGINT`, `INTEGER` and `BOOLEAN` columns alike, as they do
    /// on SQLite.
    fn to_sql(
        &self,
        ty: &Type,
        out: &mut BytesMut,
    ) -> Result<IsNull, Box<dyn Error + Sync + Send>> {
        match self {
            Value::Null => Ok(IsNull::Yes),
            Value::Int(i) => match *ty {
                Type::BOOL => (*i != 0).to_sql(ty, out),
                Type::INT8 => i.to_sql(ty, out),
                Type::INT4 => i32::try_from(*i)?.to_sql(ty, out),
                Type::INT2 => i16::try_from(*i)?.to_sql(ty, out),
                Type::FLOAT8 => (*i as f64).to_sql(ty, out),
                _ => Err(mismatch(self, ty)),
            },
            Value::Real(f) => match *ty {
                Type::FLOAT8 => f.to_sql(ty, out),
                Type::FLOAT4 => (*f as f32).to_sql(ty, out),
                _ => Err(mismatch(self, ty)),
            },
            Value::Text(s) if <&str as ToSql>::accepts(ty) => s.as_str().to_sql(ty, out),
            Value::Blob(b) if *ty == Type::BYTEA => b.as_slice().to_sql(ty, out),
            Value::Text(_) | Value::Blob(_) => Err(mismatch(self, ty)),
        }
    }

    fn accepts(_: &Type) -> bool {
        true
    }

    to_sql_checked!();
}

/// `?1` → `$1`: the statements are written with SQLite's numbered
/// parameters, which PostgreSQL spells with a dollar. None of the
/// depot's statements has a `?` inside a string literal.
fn dollars(sql: &str) -> String {
    sql.replace('?', "$")
}

fn bind(args: &[Value]) -> Vec<&(dyn ToSql + Sync)> {
    args.iter().map(|a| a as &(dyn ToSql + Sync)).collect()
}

pub(super) async fn exec(t: &Transaction<'_>, sql: &str, args: &[Value]) -> Result<u64, SqlError> {
    let st = t.prepare_cached(&dollars(sql)).await?;
    Ok(t.execute(&st, &bind(args)).await?)
}

pub(super) async fn query(
    t: &Transaction<'_>,
    sql: &str,
    args: &[Value],
) -> Result<Vec<Row>, SqlError> {
    let st = t.prepare_cached(&dollars(sql)).await?;
    let rows = t.query(&st, &bind(args)).await?;
    rows.iter().map(row).collect()
}

fn row(r: &tokio_postgres::Row) -> Result<Row, SqlError> {
    let mut out = Vec::with_capacity(r.len());
    for (i, c) in r.columns().iter().enumerate() {
        let v = match *c.type_() {
            Type::INT8 => r.try_get::<_, Option<i64>>(i)?.map(Value::Int),
            Type::INT4 => r
                .try_get::<_, Option<i32>>(i)?
                .map(|v| Value::Int(v.into())),
            Type::INT2 => r
                .try_get::<_, Option<i16>>(i)?
                .map(|v| Value::Int(v.into())),
            Type::BOOL => r
                .try_get::<_, Option<bool>>(i)?
                .map(|v| Value::Int(v.into())),
            Type::FLOAT8 => r.try_get::<_, Option<f64>>(i)?.map(Value::Real),
            Type::FLOAT4 => r
                .try_get::<_, Option<f32>>(i)?
                .map(|v| Value::Real(v.into())),
            Type::BYTEA => r.try_get::<_, Option<Vec<u8>>>(i)?.map(Value::Blob),
            _ => r.try_get::<_, Option<String>>(i)?.map(Value::Text),
        };
        out.push(v.unwrap_or(Value::Null));
    }
    Ok(Row(out))
}

/// The message's own fault: a data exception or an integrity violation
/// (SQLSTATE classes 22 and 23), or a value that does not convert. Any
/// other server error, and every failure of the connection, is the
/// store's.
pub(super) fn is_message_fault(e: &tokio_postgres::Error) -> bool {
    if e.is_closed() {
        return false;
    }
    match e.code() {
        Some(code) => {
            let class = &code.code()[..2];
            class == "22" || class == "23"
        }
        // No server error: a value that did not convert carries its cause;
        // a failed connection carries an I/O error, or nothing.
        None => std::error::Error::source(e)
            .is_some_and(|s| s.downcast_ref::<std::io::Error>().is_none()),
    }
}
