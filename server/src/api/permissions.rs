//! Who may do what (docs/api.md, Roles), checked by the extractor [`Allowed`] before the
//! request's body is parsed: a user without the role gets 403 for any body, never a 422 that
//! would tell them what the body should hold.

use super::AppState;
use super::auth::CurrentUser;
use super::error::{ApiError, ApiResult};
use crate::model::Role;
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use std::marker::PhantomData;

/// An action some roles may take (admins may take every one).
pub trait Permission {
    /// The roles, besides admin, that may.
    const ROLES: &'static [Role];
    /// The action, as a refusal names it: "a researcher may not {WHAT}".
    const WHAT: &'static str;
}

/// The signed-in user, holding permission `P`: 401 without a valid token, 403 without the role.
pub struct Allowed<P>(pub CurrentUser, PhantomData<P>);

impl<P> std::ops::Deref for Allowed<P> {
    type Target = CurrentUser;
    fn deref(&self) -> &CurrentUser {
        &self.0
    }
}

impl<P: Permission> FromRequestParts<AppState> for Allowed<P> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &AppState) -> ApiResult<Self> {
        let me = CurrentUser::from_request_parts(parts, state).await?;
        let role = me.user.role;
        if role == Role::Admin || P::ROLES.contains(&role) {
            Ok(Allowed(me, PhantomData))
        } else {
            Err(ApiError::Forbidden(format!(
                "a {} may not {}",
                role.as_str(),
                P::WHAT
            )))
        }
    }
}

macro_rules! permissions {
    ($($(#[$doc:meta])* $name:ident: [$($role:ident),*] $what:literal;)*) => {$(
        $(#[$doc])*
        pub struct $name;
        impl Permission for $name {
            const ROLES: &'static [Role] = &[$(Role::$role),*];
            const WHAT: &'static str = $what;
        }
    )*};
}

permissions! {
    /// Create patients.
    CreatePatients: [Therapist] "create patients";
    /// Edit patients and their safe range.
    EditPatients: [Therapist] "edit patients";
    /// Delete patients.
    DeletePatients: [Therapist] "delete patients";
    /// Schedule sessions.
    ScheduleSessions: [Therapist, Scheduler] "schedule sessions";
    /// Reschedule sessions.
    RescheduleSessions: [Therapist, Scheduler] "reschedule sessions";
    /// Cancel sessions.
    CancelSessions: [Therapist, Scheduler] "cancel sessions";
    /// Start a session: the robot moves.
    StartMotion: [Therapist] "start motion";
    /// Stop a session.
    StopSessions: [Therapist] "stop sessions";
    /// Reset the device after an e-stop or a fault.
    ResetDevice: [Therapist] "reset the device";
    /// Write a session's clinical notes.
    EditNotes: [Therapist] "write session notes";
    /// Export a session's samples.
    ExportSamples: [Therapist, Researcher] "export samples";
    /// Run controller comparisons in simulation.
    CompareControllers: [Researcher] "compare controllers";
    /// Create users.
    CreateUsers: [] "create users";
    /// List users.
    ListUsers: [] "list users";
    /// Change a user's role or password.
    ChangeUsers: [] "change users";
    /// Remove users.
    RemoveUsers: [] "remove users";
    /// Read the audit log.
    ReadAudit: [] "read the audit log";
}
