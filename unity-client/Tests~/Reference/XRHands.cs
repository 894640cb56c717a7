// Reference declarations of the XR Hands members Vrgps.Unity uses, written from the XR
// Hands package source, com.unity.xr.hands 1.5.0 (github.com/needle-mirror/com.unity.xr.hands,
// tag 1.5.0): Runtime/Enums.cs, XRHand.cs, XRHandJoint.cs, XRHandSubsystem.cs,
// XRHandSubsystemDescriptor.cs, XRHandSubsystemProvider.cs and Runtime/Gestures/Enums.cs,
// XRFingerShape.cs, XRFingerShapeMath.cs. Same namespaces, kinds, names, signatures and
// enum values; no bodies. CI only (see UnityEngine.cs).
using System;
using UnityEngine.SubsystemsImplementation;

namespace UnityEngine.XR.Hands
{
    public enum Handedness { Invalid, Left, Right }

    public enum XRHandFingerID { Thumb, Index, Middle, Ring, Little }

    public enum XRHandJointID
    {
        Invalid,
        BeginMarker,
        Wrist = BeginMarker,
        Palm,
        ThumbMetacarpal, ThumbProximal, ThumbDistal, ThumbTip,
        IndexMetacarpal, IndexProximal, IndexIntermediate, IndexDistal, IndexTip,
        MiddleMetacarpal, MiddleProximal, MiddleIntermediate, MiddleDistal, MiddleTip,
        RingMetacarpal, RingProximal, RingIntermediate, RingDistal, RingTip,
        LittleMetacarpal, LittleProximal, LittleIntermediate, LittleDistal, LittleTip,
        EndMarker
    }

    [Flags]
    public enum XRHandJointTrackingState
    {
        None = 0, Radius = 1 << 0, Pose = 1 << 1, LinearVelocity = 1 << 2,
        AngularVelocity = 1 << 3, WillNeverBeValid = 1 << 4, HighFidelityPose = 1 << 5,
    }

    public struct XRHandJoint : IEquatable<XRHandJoint>
    {
        public XRHandJointID id { get { throw null; } }
        public Handedness handedness { get { throw null; } }
        public XRHandJointTrackingState trackingState { get { throw null; } }
        public bool TryGetRadius(out float radius) { throw null; }
        public bool TryGetPose(out Pose pose) { throw null; }
        public bool TryGetLinearVelocity(out Vector3 linearVelocity) { throw null; }
        public bool TryGetAngularVelocity(out Vector3 angularVelocity) { throw null; }
        public bool Equals(XRHandJoint other) { throw null; }
    }

    public struct XRHand : IEquatable<XRHand>
    {
        public XRHandJoint GetJoint(XRHandJointID id) { throw null; }
        public Pose rootPose { get { throw null; } }
        public Handedness handedness { get { throw null; } }
        public bool isTracked { get { throw null; } }
        public bool Equals(XRHand other) { throw null; }
    }

    public partial class XRHandSubsystem
        : SubsystemWithProvider<XRHandSubsystem, XRHandSubsystemDescriptor, XRHandSubsystemProvider>
    {
        public XRHand leftHand { get { throw null; } }
        public XRHand rightHand { get { throw null; } }
    }

    public class XRHandSubsystemDescriptor
        : SubsystemDescriptorWithProvider<XRHandSubsystem, XRHandSubsystemProvider>
    {
    }

    public abstract class XRHandSubsystemProvider : SubsystemProvider<XRHandSubsystem> { }
}

namespace UnityEngine.XR.Hands.Gestures
{
    public enum XRFingerShapeType { FullCurl, BaseCurl, TipCurl, Pinch, Spread, }

    [Flags]
    public enum XRFingerShapeTypes
    {
        None = 0,
        FullCurl = 1 << XRFingerShapeType.FullCurl,
        BaseCurl = 1 << XRFingerShapeType.BaseCurl,
        TipCurl = 1 << XRFingerShapeType.TipCurl,
        Pinch = 1 << XRFingerShapeType.Pinch,
        Spread = 1 << XRFingerShapeType.Spread,
        All = (1 << 5) - 1
    }

    public struct XRFingerShape
    {
        public XRFingerShapeTypes types { get { throw null; } }
        public bool TryGetFullCurl(out float fullCurl) { throw null; }
        public bool TryGetBaseCurl(out float baseCurl) { throw null; }
        public bool TryGetTipCurl(out float tipCurl) { throw null; }
        public bool TryGetPinch(out float pinch) { throw null; }
        public bool TryGetSpread(out float spread) { throw null; }
    }

    public static class XRFingerShapeMath
    {
        public static XRFingerShape CalculateFingerShape(this XRHand xrHand, XRHandFingerID fingerID, XRFingerShapeTypes shapeTypes) { throw null; }
    }
}
