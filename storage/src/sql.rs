//! The catalog's two engines behind one small interface: SQLite (a file, the embedded
//! default) and PostgreSQL (a lab's shared catalog). The catalog's queries are written
//! once, with `?N` parameters and typed values; the few phrases the engines spell
//! differently come from [`Dialect`].
//!
//! Every parameter carries its type, so PostgreSQL never has to guess one, and every
//! integer column is 64-bit on both engines.

use std::collections::HashMap;

use postgres::types::{ToSql, Type};

use crate::StorageError;

/// A parameter: a typed value or a typed null.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    Int(Option<i64>),
    Real(Option<f64>),
    Text(Option<String>),
}

macro_rules! value_from {
    ($variant:ident, $t:ty, $conv:expr) => {
        impl From<$t> for Value {
            fn from(v: $t) -> Value {
                Value::$variant(Some($conv(v)))
            }
        }
        impl From<Option<$t>> for Value {
            fn from(v: Option<$t>) -> Value {
                Value::$variant(v.map($conv))
            }
        }
    };
}
value_from!(Int, i64, |v| v);
value_from!(Int, u32, i64::from);
value_from!(Int, u16, i64::from);
value_from!(Int, u64, |v: u64| i64::try_from(v).unwrap_or(i64::MAX));
value_from!(Real, f64, |v| v);
value_from!(Text, String, |v| v);
value_from!(Text, &str, str::to_owned);
value_from!(Text, &String, String::clone);

impl From<&Option<String>> for Value {
    fn from(v: &Option<String>) -> Value {
        Value::Text(v.clone())
    }
}

/// Parameters for a query: `params![a, b]`.
macro_rules! params {
    ($($v:expr),* $(,)?) => { &[$($crate::sql::Value::from($v)),*][..] };
}
pub(crate) use params;

/// One value of a result row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Cell {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
}

/// One result row.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Row(Vec<Cell>);

impl Row {
    /// Column `i` as `T`.
    pub(crate) fn get<T: FromCell>(&self, i: usize) -> Result<T, StorageError> {
        let cell = self.0.get(i).unwrap_or(&Cell::Null);
        T::from_cell(cell).ok_or_else(|| {
            StorageError::CatalogValue(format!("column {i} is {cell:?}, not {}", T::NAME))
        })
    }
}

/// What a cell reads as.
pub(crate) trait FromCell: Sized {
    const NAME: &'static str;
    fn from_cell(cell: &Cell) -> Option<Self>;
}

impl FromCell for i64 {
    const NAME: &'static str = "an integer";
    fn from_cell(cell: &Cell) -> Option<i64> {
        match cell {
            Cell::Int(v) => Some(*v),
            _ => None,
        }
    }
}
impl FromCell for u64 {
    const NAME: &'static str = "a count";
    fn from_cell(cell: &Cell) -> Option<u64> {
        i64::from_cell(cell).and_then(|v| u64::try_from(v).ok())
    }
}
impl FromCell for u32 {
    const NAME: &'static str = "a small count";
    fn from_cell(cell: &Cell) -> Option<u32> {
        i64::from_cell(cell).and_then(|v| u32::try_from(v).ok())
    }
}
impl FromCell for usize {
    const NAME: &'static str = "a count";
    fn from_cell(cell: &Cell) -> Option<usize> {
        i64::from_cell(cell).and_then(|v| usize::try_from(v).ok())
    }
}
impl FromCell for bool {
    const NAME: &'static str = "a truth value";
    fn from_cell(cell: &Cell) -> Option<bool> {
        i64::from_cell(cell).map(|v| v != 0)
    }
}
impl FromCell for f64 {
    const NAME: &'static str = "a number";
    fn from_cell(cell: &Cell) -> Option<f64> {
        match cell {
            Cell::Real(v) => Some(*v),
            Cell::Int(v) => Some(*v as f64),
            _ => None,
        }
    }
}
impl FromCell for String {
    const NAME: &'static str = "text";
    fn from_cell(cell: &Cell) -> Option<String> {
        match cell {
            Cell::Text(v) => Some(v.clone()),
            _ => None,
        }
    }
}
impl<T: FromCell> FromCell for Option<T> {
    const NAME: &'static str = T::NAME;
    fn from_cell(cell: &Cell) -> Option<Option<T>> {
        match cell {
            Cell::Null => Some(None),
            c => T::from_cell(c).map(Some),
        }
    }
}

/// Which engine, for the phrases they spell differently.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dialect {
    Sqlite,
    Postgres,
}

impl Dialect {
    /// The review queue's sort key (the expression its index is on).
    pub(crate) fn queue_key(self) -> &'static str {
        match self {
            Dialect::Sqlite => "IFNULL(qa_score, 2.0)",
            Dialect::Postgres => "COALESCE(qa_score, 2.0)",
        }
    }

    /// The newest-first sort key (the expression its index is on).
    pub(crate) fn newest_key(self) -> &'static str {
        match self {
            Dialect::Sqlite => "CAST(started_ns AS REAL)",
            Dialect::Postgres => "CAST(started_ns AS DOUBLE PRECISION)",
        }
    }

    /// Whether `needle` occurs in `haystack`, literally (no pattern characters).
    pub(crate) fn contains(self, haystack: &str, needle: &str) -> String {
        match self {
            Dialect::Sqlite => format!("instr({haystack}, {needle}) > 0"),
            Dialect::Postgres => format!("strpos({haystack}, {needle}) > 0"),
        }
    }

    /// `YYYY-MM-DD` (UTC) of a day number since the Unix epoch.
    pub(crate) fn day_of(self, day: &str) -> String {
        match self {
            Dialect::Sqlite => format!("date({day} * 86400, 'unixepoch')"),
            Dialect::Postgres => {
                format!("to_char(to_timestamp({day} * 86400) AT TIME ZONE 'UTC', 'YYYY-MM-DD')")
            }
        }
    }

    /// The highest audit sequence number ever assigned (kept when the newest row goes).
    pub(crate) fn audit_assigned(self) -> &'static str {
        match self {
            Dialect::Sqlite => "SELECT seq FROM sqlite_sequence WHERE name = 'audit'",
            Dialect::Postgres => "SELECT seq FROM audit_assigned",
        }
    }
}

/// How a transaction holds its ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TxKind {
    /// Plain: one atomic change.
    Plain,
    /// Writers one at a time, from the start (a version check, an audit row chained to
    /// the newest one): SQLite's `BEGIN IMMEDIATE`, PostgreSQL's transaction-scoped
    /// advisory lock.
    Serialized,
    /// One consistent view for a long read (the audit check).
    Snapshot,
}

/// The advisory lock every serialized PostgreSQL transaction takes ("vrgps" in ASCII).
const SERIALIZE_LOCK: i64 = 0x0076_7267_7073;

/// An open connection.
pub(crate) enum Conn {
    Sqlite(rusqlite::Connection),
    Postgres(Box<Pg>),
}

/// A PostgreSQL client, its prepared statements, and where it connects again.
pub(crate) struct Pg {
    /// Always there until dropped (see `Drop`).
    client: Option<postgres::Client>,
    statements: HashMap<(String, Vec<Type>), postgres::Statement>,
    location: crate::PostgresCatalog,
}

/// How long a lost PostgreSQL connection is tried again before an operation fails: a
/// server restart takes a second or two.
const RECONNECT_WINDOW: std::time::Duration = std::time::Duration::from_secs(15);

type Statements = HashMap<(String, Vec<Type>), postgres::Statement>;

impl Pg {
    pub(crate) fn new(client: postgres::Client, location: crate::PostgresCatalog) -> Pg {
        Pg { client: Some(client), statements: HashMap::new(), location }
    }

    /// Whether the server went away (restarted, or the network dropped).
    fn lost(&self) -> bool {
        self.client.as_ref().is_none_or(postgres::Client::is_closed)
    }

    /// Connects again, trying for up to [`RECONNECT_WINDOW`].
    fn reconnect(&mut self) -> Result<(), StorageError> {
        let deadline = std::time::Instant::now() + RECONNECT_WINDOW;
        let mut wait = std::time::Duration::from_millis(100);
        loop {
            match crate::catalog::postgres_client(&self.location) {
                Ok(client) => {
                    let old = self.client.replace(client);
                    self.statements.clear();
                    close_off_thread(old);
                    return Ok(());
                }
                Err(e) if std::time::Instant::now() + wait > deadline => return Err(e),
                Err(_) => {
                    std::thread::sleep(wait);
                    wait = (wait * 2).min(std::time::Duration::from_secs(1));
                }
            }
        }
    }

    fn parts(&mut self) -> Result<(&mut postgres::Client, &mut Statements), StorageError> {
        match &mut self.client {
            Some(client) => Ok((client, &mut self.statements)),
            None => Err(StorageError::CatalogValue("the connection is closed".into())),
        }
    }
}

impl Drop for Pg {
    /// The synchronous client runs a small tokio runtime of its own, and neither closing
    /// the connection nor that runtime may happen on an async thread: a catalog dropped
    /// there (a server's state, at its end) is closed on a thread of its own.
    fn drop(&mut self) {
        close_off_thread(self.client.take());
    }
}

fn close_off_thread(client: Option<postgres::Client>) {
    if let Some(client) = client {
        let closing =
            std::thread::Builder::new().name("catalog-close".into()).spawn(move || drop(client));
        if let Ok(thread) = closing {
            let _ = thread.join();
        }
    }
}

/// An open transaction; dropped without `commit`, it rolls back.
pub(crate) enum Tx<'a> {
    Sqlite(rusqlite::Transaction<'a>),
    Postgres { tx: postgres::Transaction<'a>, statements: &'a mut Statements },
}

/// What both a connection and a transaction run.
pub(crate) trait Sql {
    /// The engine.
    fn dialect(&self) -> Dialect;
    /// Runs one statement; the rows it changed.
    fn execute(&mut self, sql: &str, params: &[Value]) -> Result<u64, StorageError>;
    /// Runs one query; its rows.
    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, StorageError>;
    /// Runs statements without parameters (migrations).
    fn batch(&mut self, sql: &str) -> Result<(), StorageError>;

    /// The first row, if any.
    fn query_opt(&mut self, sql: &str, params: &[Value]) -> Result<Option<Row>, StorageError> {
        Ok(self.query(sql, params)?.into_iter().next())
    }
}

impl Conn {
    /// Runs `op`; if it failed because a PostgreSQL connection was lost, connects again and
    /// runs it once more (the failed attempt committed nothing: the connection was gone).
    pub(crate) fn retrying<T>(
        &mut self,
        mut op: impl FnMut(&mut Conn) -> Result<T, StorageError>,
    ) -> Result<T, StorageError> {
        match op(self) {
            Err(e) => match self {
                Conn::Postgres(pg) if pg.lost() => {
                    pg.reconnect().map_err(|_| e)?;
                    op(self)
                }
                _ => Err(e),
            },
            ok => ok,
        }
    }

    /// Begins a transaction.
    pub(crate) fn transaction(&mut self, kind: TxKind) -> Result<Tx<'_>, StorageError> {
        match self {
            Conn::Sqlite(c) => {
                let behavior = match kind {
                    TxKind::Serialized => rusqlite::TransactionBehavior::Immediate,
                    TxKind::Plain | TxKind::Snapshot => rusqlite::TransactionBehavior::Deferred,
                };
                Ok(Tx::Sqlite(c.transaction_with_behavior(behavior)?))
            }
            Conn::Postgres(pg) => {
                let (client, statements) = pg.parts()?;
                let mut tx = match kind {
                    TxKind::Snapshot => client
                        .build_transaction()
                        .isolation_level(postgres::IsolationLevel::RepeatableRead)
                        .read_only(true)
                        .start()?,
                    TxKind::Plain | TxKind::Serialized => client.transaction()?,
                };
                if kind == TxKind::Serialized {
                    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&SERIALIZE_LOCK])?;
                }
                Ok(Tx::Postgres { tx, statements })
            }
        }
    }
}

impl Tx<'_> {
    /// Commits.
    pub(crate) fn commit(self) -> Result<(), StorageError> {
        match self {
            Tx::Sqlite(tx) => tx.commit()?,
            Tx::Postgres { tx, .. } => tx.commit()?,
        }
        Ok(())
    }
}

impl Sql for Conn {
    fn dialect(&self) -> Dialect {
        match self {
            Conn::Sqlite(_) => Dialect::Sqlite,
            Conn::Postgres(_) => Dialect::Postgres,
        }
    }

    fn execute(&mut self, sql: &str, params: &[Value]) -> Result<u64, StorageError> {
        self.retrying(|conn| match conn {
            Conn::Sqlite(c) => sqlite_execute(c, sql, params),
            Conn::Postgres(pg) => {
                let (client, statements) = pg.parts()?;
                pg_execute(client, statements, sql, params)
            }
        })
    }

    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, StorageError> {
        self.retrying(|conn| match conn {
            Conn::Sqlite(c) => sqlite_query(c, sql, params),
            Conn::Postgres(pg) => {
                let (client, statements) = pg.parts()?;
                pg_query(client, statements, sql, params)
            }
        })
    }

    fn batch(&mut self, sql: &str) -> Result<(), StorageError> {
        self.retrying(|conn| {
            match conn {
                Conn::Sqlite(c) => c.execute_batch(sql)?,
                Conn::Postgres(pg) => pg.parts()?.0.batch_execute(sql)?,
            }
            Ok(())
        })
    }
}

impl Sql for Tx<'_> {
    fn dialect(&self) -> Dialect {
        match self {
            Tx::Sqlite(_) => Dialect::Sqlite,
            Tx::Postgres { .. } => Dialect::Postgres,
        }
    }

    fn execute(&mut self, sql: &str, params: &[Value]) -> Result<u64, StorageError> {
        match self {
            Tx::Sqlite(tx) => sqlite_execute(tx, sql, params),
            Tx::Postgres { tx, statements } => pg_execute(tx, statements, sql, params),
        }
    }

    fn query(&mut self, sql: &str, params: &[Value]) -> Result<Vec<Row>, StorageError> {
        match self {
            Tx::Sqlite(tx) => sqlite_query(tx, sql, params),
            Tx::Postgres { tx, statements } => pg_query(tx, statements, sql, params),
        }
    }

    fn batch(&mut self, sql: &str) -> Result<(), StorageError> {
        match self {
            Tx::Sqlite(tx) => tx.execute_batch(sql)?,
            Tx::Postgres { tx, .. } => tx.batch_execute(sql)?,
        }
        Ok(())
    }
}

fn sqlite_params(params: &[Value]) -> impl Iterator<Item = rusqlite::types::Value> + '_ {
    use rusqlite::types::Value as V;
    params.iter().map(|p| match p {
        Value::Int(Some(v)) => V::Integer(*v),
        Value::Real(Some(v)) => V::Real(*v),
        Value::Text(Some(v)) => V::Text(v.clone()),
        Value::Int(None) | Value::Real(None) | Value::Text(None) => V::Null,
    })
}

fn sqlite_execute(
    c: &rusqlite::Connection,
    sql: &str,
    params: &[Value],
) -> Result<u64, StorageError> {
    let mut stmt = c.prepare_cached(sql)?;
    Ok(stmt.execute(rusqlite::params_from_iter(sqlite_params(params)))? as u64)
}

fn sqlite_query(
    c: &rusqlite::Connection,
    sql: &str,
    params: &[Value],
) -> Result<Vec<Row>, StorageError> {
    use rusqlite::types::ValueRef;
    let mut stmt = c.prepare_cached(sql)?;
    let columns = stmt.column_count();
    let mut rows = stmt.query(rusqlite::params_from_iter(sqlite_params(params)))?;
    let mut out = Vec::new();
    while let Some(r) = rows.next()? {
        let mut cells = Vec::with_capacity(columns);
        for i in 0..columns {
            cells.push(match r.get_ref(i)? {
                ValueRef::Null => Cell::Null,
                ValueRef::Integer(v) => Cell::Int(v),
                ValueRef::Real(v) => Cell::Real(v),
                ValueRef::Text(t) => Cell::Text(String::from_utf8_lossy(t).into_owned()),
                ValueRef::Blob(_) => {
                    return Err(StorageError::CatalogValue(format!("column {i} is a blob")));
                }
            });
        }
        out.push(Row(cells));
    }
    Ok(out)
}

/// `?N` placeholders as PostgreSQL's `$N` (the catalog's SQL has no `?` in its literals).
pub(crate) fn postgres_placeholders(sql: &str) -> String {
    sql.replace('?', "$")
}

fn pg_statement<C: postgres::GenericClient>(
    c: &mut C,
    statements: &mut Statements,
    sql: &str,
    params: &[Value],
) -> Result<postgres::Statement, StorageError> {
    let types: Vec<Type> = params
        .iter()
        .map(|p| match p {
            Value::Int(_) => Type::INT8,
            Value::Real(_) => Type::FLOAT8,
            Value::Text(_) => Type::TEXT,
        })
        .collect();
    let key = (sql.to_owned(), types);
    if let Some(s) = statements.get(&key) {
        return Ok(s.clone());
    }
    let statement = c.prepare_typed(&postgres_placeholders(sql), &key.1)?;
    statements.insert(key, statement.clone());
    Ok(statement)
}

fn pg_params(params: &[Value]) -> Vec<&(dyn ToSql + Sync)> {
    params
        .iter()
        .map(|p| match p {
            Value::Int(v) => v as &(dyn ToSql + Sync),
            Value::Real(v) => v as &(dyn ToSql + Sync),
            Value::Text(v) => v as &(dyn ToSql + Sync),
        })
        .collect()
}

fn pg_execute<C: postgres::GenericClient>(
    c: &mut C,
    statements: &mut Statements,
    sql: &str,
    params: &[Value],
) -> Result<u64, StorageError> {
    let statement = pg_statement(c, statements, sql, params)?;
    Ok(c.execute(&statement, &pg_params(params))?)
}

fn pg_query<C: postgres::GenericClient>(
    c: &mut C,
    statements: &mut Statements,
    sql: &str,
    params: &[Value],
) -> Result<Vec<Row>, StorageError> {
    let statement = pg_statement(c, statements, sql, params)?;
    let rows = c.query(&statement, &pg_params(params))?;
    rows.iter().map(pg_row).collect()
}

fn pg_row(r: &postgres::Row) -> Result<Row, StorageError> {
    let mut cells = Vec::with_capacity(r.len());
    for (i, column) in r.columns().iter().enumerate() {
        let t = column.type_();
        let cell = if *t == Type::INT8 {
            r.try_get::<_, Option<i64>>(i)?.map(Cell::Int)
        } else if *t == Type::INT4 {
            r.try_get::<_, Option<i32>>(i)?.map(|v| Cell::Int(v.into()))
        } else if *t == Type::INT2 {
            r.try_get::<_, Option<i16>>(i)?.map(|v| Cell::Int(v.into()))
        } else if *t == Type::BOOL {
            r.try_get::<_, Option<bool>>(i)?.map(|v| Cell::Int(v.into()))
        } else if *t == Type::FLOAT8 {
            r.try_get::<_, Option<f64>>(i)?.map(Cell::Real)
        } else if *t == Type::FLOAT4 {
            r.try_get::<_, Option<f32>>(i)?.map(|v| Cell::Real(v.into()))
        } else if *t == Type::TEXT || *t == Type::VARCHAR || *t == Type::NAME || *t == Type::BPCHAR
        {
            r.try_get::<_, Option<String>>(i)?.map(Cell::Text)
        } else {
            return Err(StorageError::CatalogValue(format!(
                "column {} has type {t}, which the catalog never uses",
                column.name()
            )));
        };
        cells.push(cell.unwrap_or(Cell::Null));
    }
    Ok(Row(cells))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_become_dollars() {
        assert_eq!(
            postgres_placeholders("SELECT a FROM t WHERE b = ?1 AND c = ?12"),
            "SELECT a FROM t WHERE b = $1 AND c = $12"
        );
    }

    #[test]
    fn cells_read_as_their_types_and_refuse_others() {
        let row = Row(vec![Cell::Int(3), Cell::Null, Cell::Text("x".into()), Cell::Real(0.5)]);
        assert_eq!(row.get::<i64>(0).expect("cell"), 3);
        assert_eq!(row.get::<Option<i64>>(1).expect("cell"), None);
        assert_eq!(row.get::<String>(2).expect("cell"), "x");
        assert_eq!(row.get::<f64>(0).expect("cell"), 3.0);
        assert!(row.get::<String>(0).is_err());
        assert!(row.get::<i64>(1).is_err(), "a null is not an integer");
        assert!(row.get::<u64>(3).is_err());
    }
}
