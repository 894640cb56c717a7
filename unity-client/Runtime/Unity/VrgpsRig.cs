// The annotator's rig on the headset: owns the connection to the server, and each frame
// sends the head pose and both hands (stamped with the headset clock at the time Unity
// predicted them for), lets the interacting hand place the axis before a take, and turns a
// pinch of the other hand into the start/stop gesture with a visible and audible cue.
// Thin: the logic is in Vrgps.Core (tested under Mono); this only reads Unity, XR Hands
// and OpenXR, and the values each runtime API gives are listed in the package README.
using System;
using System.Collections.Generic;
using UnityEngine;
using UnityEngine.XR;
using UnityEngine.XR.Hands;
using UnityEngine.XR.Hands.Gestures;
using Vrgps.Core;
// Vrgps.Core and Unity both have these names (UnityEngine.Joint, UnityEngine.XR.Hand,
// UnityEngine.XR.Hands.Handedness): the protocol's are meant here.
using Handedness = Vrgps.Core.Handedness;
using Hand = Vrgps.Core.Hand;
using Joint = Vrgps.Core.Joint;

namespace Vrgps.Unity
{
    public sealed class VrgpsRig : MonoBehaviour
    {
        [Header("Server")]
        [Tooltip("ws://LAPTOP:8080/v1/rigs/RIG/headset")]
        public string serverUrl = "ws://192.168.1.10:8080/v1/rigs/rig-1/headset";
        public string rigToken = "rig-1-dev-token";
        [Tooltip("For a wss:// Server Url: the server's certificate SHA-256 fingerprint (its log and /healthz show it). Only that certificate is accepted.")]
        public string serverCertificateSha256 = "";

        [Header("Take")]
        public string objectId = "box-001";
        public PartClass partClass = PartClass.Lid;
        public ushort view = 0;
        [Tooltip("The hand that touches the object; the other hand's pinch starts and stops takes.")]
        public Handedness interactingHand = Handedness.Right;

        [Header("Scene")]
        [Tooltip("The XR Origin's camera (the head); none: the main camera.")]
        public Transform head;
        [Tooltip("The XR Origin's tracking space (its Camera Offset), which XR poses are relative to; none: the head's parent.")]
        public Transform trackingSpace;
        [Tooltip("Played on start (and, pitched down, on stop).")]
        public AudioSource cue;

        public HeadsetClient Client { get; private set; }
        /// <summary>Takes the server has recorded this session.</summary>
        public uint TakeCount { get { var s = Client == null ? null : Client.LastRecordingState; return s == null ? 0 : s.TakeCount; } }
        /// <summary>The axis being placed (q1, q2), in the Unity world.</summary>
        public readonly AxisEditor Axis = new AxisEditor();
        /// <summary>The interacting hand's thumb–index midpoint, when tracked.</summary>
        public Vector3? PartPoint { get; private set; }
        /// <summary>When the last start/stop gesture was seen (for the panel's flash).</summary>
        public float LastCueTime { get; private set; }
        /// <summary>The head's tracking state as last sent.</summary>
        public TrackingState HeadState { get; private set; }
        /// <summary>Where the last hands' pinch strengths came from.</summary>
        public PinchSource PinchFrom { get; private set; }
        /// <summary>Recentres of the tracking origin seen since start.</summary>
        public uint Recentres { get { return recentres.Count; } }
        /// <summary>The interacting hand's index tip in the world, when tracked (for the
        /// panel's poke buttons).</summary>
        public Vector3? InteractingIndexTip { get; private set; }

        readonly PinchGesture recordGesture = new PinchGesture();
        readonly PinchGesture placeGesture = new PinchGesture();
        readonly RecentreCounter recentres = new RecentreCounter();
        XRHandSubsystem hands;
        XRDisplaySubsystem display;
        float nextStatus;

        void Start()
        {
            if (head == null && Camera.main != null) head = Camera.main.transform;
            if (trackingSpace == null && head != null) trackingSpace = head.parent;
            var hello = new Hello
            {
                DeviceId = SystemInfo.deviceUniqueIdentifier,
                AppVersion = Application.version,
                TrackingOrigin = TrackingOrigin.Stage,
                InteractingHand = interactingHand,
            };
            Client = new HeadsetClient(new Uri(serverUrl), rigToken, hello, new MonotonicClock());
            Client.PinnedCertificateSha256 = serverCertificateSha256;
            Client.Log += line => Debug.Log("[vrgps] " + line);
            Client.Start();
            Client.SelectObject(objectId, partClass);
            Client.SetView(view);
            UseStageOrigin();
            if (cue != null && cue.clip == null) cue.clip = Beep();
        }

        /// <summary>The cue's sound when none is set: 80 ms of 880 Hz, faded in and out.</summary>
        static AudioClip Beep()
        {
            const int rate = 44100, n = rate * 8 / 100;
            var samples = new float[n];
            for (int i = 0; i < n; i++)
            {
                float fade = Math.Min(1f, Math.Min(i, n - i) / (rate * 0.01f));
                samples[i] = 0.4f * fade * (float)Math.Sin(2 * Math.PI * 880 * i / rate);
            }
            var clip = AudioClip.Create("vrgps cue", n, 1, rate, false);
            clip.SetData(samples, 0);
            return clip;
        }

        /// <summary>The stage origin: OpenXR's Floor mode maps to STAGE only while
        /// recentring is off (with it on, the plugin picks LOCAL_FLOOR, which a recentre
        /// moves). A recentre or a redrawn boundary still moves it: each is counted
        /// (<c>trackingOriginUpdated</c>) and reported in every Status.</summary>
        void UseStageOrigin()
        {
            UnityEngine.XR.OpenXR.OpenXRSettings.SetAllowRecentering(false);
            var inputs = new List<XRInputSubsystem>();
            SubsystemManager.GetSubsystems(inputs);
            foreach (var input in inputs)
            {
                if (!input.TrySetTrackingOriginMode(TrackingOriginModeFlags.Floor))
                    Debug.LogWarning("[vrgps] the runtime refused the Floor (stage) tracking origin");
                input.trackingOriginUpdated += _ => recentres.OriginUpdated(Client.NowNs());
            }
        }

        void OnDestroy()
        {
            if (Client != null) Client.Stop();
        }

        void OnApplicationQuit()
        {
            if (Client != null) Client.Stop();
        }

        /// <summary>Choose another object, part class or view (from the panel's buttons).</summary>
        public void Choose(string newObjectId, PartClass newClass, ushort newView)
        {
            objectId = newObjectId;
            partClass = newClass;
            view = newView;
            Client.SelectObject(objectId, partClass);
            Client.SetView(view);
        }

        /// <summary>The headset-clock time the poses read now are valid for: Unity predicts
        /// them for the frame's display time.</summary>
        long PoseTimeNs()
        {
            long now = Client.NowNs();
            if (display == null || !display.running)
            {
                var list = new List<XRDisplaySubsystem>();
                SubsystemManager.GetSubsystems(list);
                display = list.Count > 0 ? list[0] : null;
            }
            float latency = 0, refresh = 0;
            bool haveLatency = display != null && display.TryGetMotionToPhoton(out latency);
            bool haveRefresh = display != null && display.TryGetDisplayRefreshRate(out refresh);
            return DeviceInputs.PoseValidAtNs(now, haveLatency, latency, haveRefresh, refresh);
        }

        /// <summary>The head's tracking state from the runtime.</summary>
        static TrackingState ReadHeadState()
        {
            var device = InputDevices.GetDeviceAtXRNode(XRNode.CenterEye);
            bool tracked, valid = device.isValid;
            InputTrackingState state;
            if (!valid || !device.TryGetFeatureValue(CommonUsages.isTracked, out tracked)) tracked = false;
            if (!valid || !device.TryGetFeatureValue(CommonUsages.trackingState, out state)) state = InputTrackingState.None;
            return DeviceInputs.HeadTracking(valid, tracked,
                (state & InputTrackingState.Position) != 0, (state & InputTrackingState.Rotation) != 0);
        }

        void Update()
        {
            if (Client == null) return;
            long poseNs = PoseTimeNs();
            HeadState = ReadHeadState();
            if (head != null)
                Client.SendPose(ToVec(head.position), ToQuat(head.rotation), HeadState, poseNs);
            if (hands == null || !hands.running)
            {
                var list = new List<XRHandSubsystem>();
                SubsystemManager.GetSubsystems(list);
                hands = list.Count > 0 ? list[0] : null;
            }
            if (hands != null)
            {
                PinchSource leftFrom, rightFrom;
                var left = ToHand(hands.leftHand, trackingSpace, out leftFrom);
                var right = ToHand(hands.rightHand, trackingSpace, out rightFrom);
                Client.SendHands(left, right, poseNs);
                var interacting = interactingHand == Handedness.Right ? right : left;
                var other = interactingHand == Handedness.Right ? left : right;
                PinchFrom = interactingHand == Handedness.Right ? rightFrom : leftFrom;
                HandleRecordGesture(other, poseNs);
                HandleAxis(interacting, poseNs);
            }
            if (Time.time >= nextStatus || HeadState == TrackingState.NotTracked)
            {
                nextStatus = Time.time + 2f;
                Client.SendStatus(SystemInfo.batteryLevel, SystemInfo.batteryStatus == BatteryStatus.Charging,
                    HeadState == TrackingState.NotTracked, recentres.Count);
            }
        }

        void HandleRecordGesture(Hand other, long now)
        {
            if (!recordGesture.Update(other, now)) return;
            // The server's detector sees the same pinch in the hands stream; this is the
            // headset's belief (in every pose) and the annotator's cue.
            Client.Recording = !Client.Recording;
            LastCueTime = Time.time;
            if (cue != null)
            {
                cue.pitch = Client.Recording ? 1.2f : 0.8f;
                cue.Play();
            }
        }

        void HandleAxis(Hand interacting, long now)
        {
            PartPoint = null;
            InteractingIndexTip = null;
            if (!interacting.Tracked) return;
            var a = interacting.Joints[Hand.ThumbTip].Position;
            var b = interacting.Joints[Hand.IndexTip].Position;
            InteractingIndexTip = new Vector3(b.X, b.Y, b.Z);
            var mid = new Vec3((a.X + b.X) / 2, (a.Y + b.Y) / 2, (a.Z + b.Z) / 2);
            PartPoint = new Vector3(mid.X, mid.Y, mid.Z);
            // The axis is placed before a take, not while the part is being moved.
            if (Client.Recording) return;
            placeGesture.Update(interacting, now);
            var edit = Axis.Update(placeGesture.Closed, mid, now);
            if (edit != null) Client.PlacePoint(edit.Point, edit.Action, edit.Position);
        }

        static Hand ToHand(XRHand hand, Transform space, out PinchSource source)
        {
            var h = new Hand { Tracked = hand.isTracked, Confidence = hand.isTracked ? 1f : 0f };
            for (int i = 0; i < Hand.JointCount; i++)
            {
                var joint = hand.GetJoint((XRHandJointID)JointOrder.UnityIdOf(i));
                var j = new Joint { Rotation = Quat.Identity };
                Pose pose;
                if (joint.TryGetPose(out pose))
                {
                    // Into the world, where the head and the axis points are.
                    if (space != null) pose = new Pose(space.TransformPoint(pose.position), space.rotation * pose.rotation);
                    j.Position = ToVec(pose.position);
                    j.Rotation = ToQuat(pose.rotation);
                    j.Flags = JointFlags.All;
                }
                float radius;
                if (joint.TryGetRadius(out radius)) j.RadiusM = Mathf.Clamp01(radius);
                h.Joints[i] = j;
            }
            // The pinch from XR Hands' finger shape of the index finger (the provider's
            // configuration: 1 at a 10 mm tip gap, 0 at 45 mm), not a gap of our own.
            float pinch = 0;
            bool shapeValid = hand.isTracked
                && hand.CalculateFingerShape(XRHandFingerID.Index, XRFingerShapeTypes.Pinch).TryGetPinch(out pinch);
            h.PinchStrength = DeviceInputs.PinchStrength(shapeValid, pinch, out source);
            return h;
        }

        static Vec3 ToVec(Vector3 v) { return new Vec3(v.x, v.y, v.z); }

        static Quat ToQuat(Quaternion q) { return new Quat(q.x, q.y, q.z, q.w).Normalised(); }
    }
}
